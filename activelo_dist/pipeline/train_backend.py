"""Ray Train's torch backend, kept on the loopback for a local cluster.

Ray's ``_TorchBackend`` initialises the process group with ``env://``: rank 0 starts torch's
``TCPStore`` server, which listens on every interface (``*:PORT``) whatever ``MASTER_ADDR`` is,
even with a single worker. On a local cluster (worker 0 on 127.0.0.1) this backend binds that
socket itself to 127.0.0.1 and hands it to the store (``master_listen_fd``), so every listener
of a local run stays on the loopback (tests/test_hardening.py checks it with psutil). On a real
cluster (a routable worker address) it is Ray's own setup, unchanged.

Why a subclass of a private class: Ray (2.60) has no public way to choose where the store
listens. ``TorchConfig``'s public fields are ``backend``, ``init_method`` ("env" or "tcp") and
``timeout_s``; both init methods end in ``dist.init_process_group(init_method=URL)``, whose
TCPStore server binds every interface, and Ray exposes no hook between choosing the address and
creating the store. So this module subclasses ``_TorchBackend`` and reuses the private
``_set_torch_distributed_env_vars``. ``tests/test_private_apis.py`` pins every Ray name and
signature used here (and TorchConfig's public fields: a new one may be the public way) so that a
Ray upgrade that changes them fails there, by name, rather than inside a training run.
"""

from __future__ import annotations

import logging
import os
import socket
from datetime import timedelta

from ray.train.torch import TorchConfig
from ray.train.torch.config import _set_torch_distributed_env_vars, _TorchBackend

logger = logging.getLogger(__name__)

LOOPBACK = "127.0.0.1"
_LISTEN: dict[str, socket.socket] = {}  # worker 0's bound socket, kept open until the store owns it


def _worker_address() -> str:
    import ray

    return ray.util.get_node_ip_address()


def _bind_loopback() -> int:
    """On worker 0: a socket bound to 127.0.0.1 on a free port, listening; returns the port."""
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    s.bind((LOOPBACK, 0))
    s.listen(128)
    _LISTEN["sock"] = s
    return int(s.getsockname()[1])


def _init_loopback_group(backend: str, world_rank: int, world_size: int, port: int, timeout_s: int) -> None:
    import torch.distributed as dist

    os.environ["MASTER_ADDR"] = LOOPBACK
    os.environ["MASTER_PORT"] = str(port)
    timeout = timedelta(seconds=timeout_s)
    if world_rank == 0:
        sock = _LISTEN.pop("sock")
        store = dist.TCPStore(LOOPBACK, port, world_size, True, timeout, wait_for_workers=False,
                              master_listen_fd=sock.detach())
    else:
        store = dist.TCPStore(LOOPBACK, port, world_size, False, timeout)
    dist.init_process_group(backend=backend, store=store, rank=world_rank, world_size=world_size, timeout=timeout)


class _LoopbackTorchBackend(_TorchBackend):
    # same signature as ray's _TorchBackend.on_start, which narrows Backend's BackendConfig the same way
    def on_start(self, worker_group, backend_config: TorchConfig):  # type: ignore[override]
        addr = worker_group.execute_single(0, _worker_address)
        if addr != LOOPBACK:
            return super().on_start(worker_group, backend_config)
        backend = backend_config.backend or "gloo"
        port = worker_group.execute_single(0, _bind_loopback)
        worker_group.execute(_set_torch_distributed_env_vars)
        import ray

        ray.get([
            worker_group.execute_single_async(i, _init_loopback_group, backend=backend, world_rank=i,
                                              world_size=len(worker_group), port=port,
                                              timeout_s=backend_config.timeout_s)
            for i in range(len(worker_group))
        ])


class LoopbackTorchConfig(TorchConfig):
    """``TorchConfig`` whose process group listens on 127.0.0.1 when the workers run there."""

    @property
    def backend_cls(self):
        return _LoopbackTorchBackend
