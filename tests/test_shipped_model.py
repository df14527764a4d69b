"""The shipped model (models/synthetic-benchmark.pt): trained on synthetic data only, it must load
with the public API and register the real KITTI slice close to classical ICP."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from activelo_dist.core.se3 import se3_inverse
from activelo_dist.data.kitti import KittiSequence
from activelo_dist.data.preprocess import PreprocessParams, ScanCache
from activelo_dist.model.infer import load_checkpoint, predict_sequence

SHIPPED = Path(__file__).resolve().parents[1] / "models" / "synthetic-benchmark.pt"


def test_shipped_model_is_small_and_holds_no_optimizer_state():
    assert SHIPPED.is_file(), f"{SHIPPED} missing (see models/README.md)"
    assert SHIPPED.stat().st_size < 2 * 2**20
    model, meta = load_checkpoint(SHIPPED)
    assert "optimizer_state" not in meta and meta["preprocess"]["n_points"] == 512
    assert model.params.dense_iterations > 0


@pytest.mark.parametrize("sequence", ["03", "05", "07"])
def test_shipped_model_registers_real_kitti(kitti_root, tmp_path, sequence):
    """Frames 0-4 of real KITTI sequences, never seen in training: per-pair error well under ICP's
    reach on 512 points (the 40-pair figures are in docs/model.md)."""
    model, meta = load_checkpoint(SHIPPED)
    cache = ScanCache(tmp_path, PreprocessParams.from_dict(meta["preprocess"]))
    T_world = predict_sequence(model, meta, kitti_root, sequence, cache)
    P = KittiSequence(kitti_root, sequence).poses[: len(T_world)]
    rel_pred = se3_inverse(T_world[:-1]) @ T_world[1:]
    rel_gt = se3_inverse(P[:-1]) @ P[1:]
    err = np.linalg.norm(rel_pred[:, :3, 3] - rel_gt[:, :3, 3], axis=1)
    identity = np.linalg.norm(rel_gt[:, :3, 3], axis=1)
    assert err.mean() < 0.1, err
    assert err.mean() < 0.2 * identity.mean()
