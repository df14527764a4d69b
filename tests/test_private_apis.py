"""The private names of Ray and KISS-ICP this package relies on, pinned: an upgrade that renames or
changes one fails here, by name, instead of deep inside a training run or a baseline."""

import dataclasses
import inspect

import numpy as np
import pytest


def test_ray_torch_backend_internals_used_by_the_loopback_backend():
    """``pipeline/train_backend.py`` subclasses ``_TorchBackend`` because Ray offers no public way
    to keep the TCPStore on 127.0.0.1; what it uses of Ray must still be there, with these shapes."""
    from ray.train._internal.base_worker_group import BaseWorkerGroup
    from ray.train.torch import TorchConfig
    from ray.train.torch.config import _set_torch_distributed_env_vars, _TorchBackend

    from activelo_dist.pipeline.train_backend import LoopbackTorchConfig, _LoopbackTorchBackend

    assert list(inspect.signature(_TorchBackend.on_start).parameters) == ["self", "worker_group", "backend_config"]
    assert list(inspect.signature(_set_torch_distributed_env_vars).parameters) == []
    for name in ("execute", "execute_single", "execute_single_async", "__len__"):
        assert callable(getattr(BaseWorkerGroup, name, None)), f"Ray's worker group lost {name}"
    # TorchConfig's public knobs: none chooses the store's listen address. A new field may be the
    # public way to do it: then drop the subclass (see the module's docstring).
    assert {f.name for f in dataclasses.fields(TorchConfig)} == {"backend", "init_method", "timeout_s"}
    assert TorchConfig().backend_cls is _TorchBackend
    assert issubclass(LoopbackTorchConfig().backend_cls, _TorchBackend)
    assert LoopbackTorchConfig().backend_cls is _LoopbackTorchBackend
    assert LoopbackTorchConfig(backend="gloo").to_dict() == TorchConfig(backend="gloo").to_dict()


def test_kiss_icp_kitti_scan_correction_binding():
    """``data/baselines.py`` calls KISS-ICP's private ``_correct_kitti_scan`` (its public form is
    only inside its KITTI folder reader). It rotates each point by 0.205° about ``p × ẑ``: the range
    is kept, a point on the horizon rises by r·sin(0.205°)."""
    kiss_icp_pybind = pytest.importorskip("kiss_icp.pybind.kiss_icp_pybind")

    pts = np.array([[10.0, 0.0, 0.0], [0.0, -20.0, 1.0], [3.0, 4.0, -1.5]])
    out = np.asarray(kiss_icp_pybind._correct_kitti_scan(kiss_icp_pybind._Vector3dVector(pts)))
    assert out.shape == (3, 3)
    assert np.allclose(np.linalg.norm(out, axis=1), np.linalg.norm(pts, axis=1), atol=1e-12)
    a = np.radians(0.205)
    assert np.allclose(out[0], [10.0 * np.cos(a), 0.0, 10.0 * np.sin(a)], atol=1e-12)
    # the azimuth is unchanged: the rotation axis lies in the horizontal plane
    assert np.allclose(np.arctan2(out[:, 1], out[:, 0]), np.arctan2(pts[:, 1], pts[:, 0]), atol=1e-12)
