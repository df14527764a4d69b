"""Starting or joining Ray, the same way everywhere."""

from __future__ import annotations

import logging
import os

import ray

from activelo_dist.config import RayConfig

logger = logging.getLogger(__name__)


LOOPBACK_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


def _loopback_only() -> None:
    """Keep a local single-node cluster on 127.0.0.1.

    Ray 2.60 resolves a loopback ``node_ip_address`` to the host's routable address and binds
    its services there and on 0.0.0.0. Ray's single-machine mode (the one it uses on macOS and
    Windows, switched by ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``) keeps every address on the
    loopback. The variable is read at import, so it is set for the processes Ray starts (they
    inherit the environment) and the already-imported constant is set for this process.
    """
    os.environ[LOOPBACK_ENV] = "0"
    from ray._private import ray_constants

    ray_constants.ENABLE_RAY_CLUSTER = False


def init_ray(ray_cfg: RayConfig | None = None, **overrides) -> None:
    """Join the cluster named by ``ray.address`` (or ``RAY_ADDRESS``) or start a local one.

    Idempotent: a second call with Ray already up does nothing. A local cluster binds to
    127.0.0.1 only, with the dashboard off (docs/cluster.md).
    """
    if ray.is_initialized():
        return
    cfg = ray_cfg or RayConfig()
    address = cfg.address or os.environ.get("RAY_ADDRESS", "")
    # Quieter workers; progress bars stay on.
    kwargs: dict = {"log_to_driver": True, "configure_logging": True, "logging_level": logging.WARNING}
    if address:
        kwargs["address"] = address
    else:
        _loopback_only()
        kwargs.update(num_cpus=cfg.num_cpus, include_dashboard=False, _node_ip_address="127.0.0.1")
    kwargs.update(overrides)
    logger.info("ray.init(%s)", {k: v for k, v in kwargs.items() if k != "runtime_env"})
    ray.init(**kwargs)
    try:
        ctx = ray.data.DataContext.get_current()
        ctx.enable_progress_bars = True
    except Exception:  # pragma: no cover - older/newer API
        pass
