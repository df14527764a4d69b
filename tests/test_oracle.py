"""Only the oracle reads the pool's ground truth: AIS scores do not change without the pose files.

Real parts: the shipped model (models/synthetic-benchmark.pt), the synthetic `tiny` pool on disk,
the scoring job's actor classes run in process (no Ray needed for the claim).
"""

from pathlib import Path

import numpy as np
import pytest

from activelo_dist.errors import DataError
from tests.helpers import copy_pool

MODEL = Path(__file__).resolve().parents[1] / "models" / "synthetic-benchmark.pt"


def _batch(catalog: Path) -> dict:
    from activelo_dist.data.catalog import Catalog

    rows = Catalog.read(catalog).split("pool").rows()
    return {"root": np.asarray([r["root"] for r in rows]), "sequence_id": np.asarray([r["sequence_id"] for r in rows])}


def _kwargs(pil_dense: bool) -> dict:
    from activelo_dist.model.infer import load_checkpoint

    _, meta = load_checkpoint(str(MODEL))
    return {"checkpoint": str(MODEL), "cache_root": None, "preprocess": meta["preprocess"],
            "params": {"n_augmentations": 3, "seed": 0, "round_idx": 1, "pil_dense": pil_dense},
            "max_pairs": 2, "pairs_per_forward": 4}


@pytest.mark.parametrize("pil_dense", [False, True])
def test_removing_the_pool_pose_files_changes_no_ais_score(tiny_pool, tmp_path, pil_dense):
    from activelo_dist.model.oracle import OracleScorer
    from activelo_dist.model.scoring import SequenceScorer

    catalog = copy_pool(tiny_pool, tmp_path / "pool")
    batch = _batch(catalog)
    before = SequenceScorer(**_kwargs(pil_dense))(batch)
    oracle = OracleScorer(**_kwargs(pil_dense))(batch)
    assert np.all(np.isfinite(oracle["oracle_error"])) and np.all(oracle["n_pairs"] == 2)
    removed = 0
    for sid in batch["sequence_id"]:
        (tmp_path / "pool" / "poses" / f"{sid}.txt").unlink()
        removed += 1
    assert removed == 5
    after = SequenceScorer(**_kwargs(pil_dense))(batch)  # a fresh actor: nothing remembered
    assert set(after) == set(before)
    for k in before:
        np.testing.assert_array_equal(after[k], before[k], err_msg=k)
    # the oracle is the one that needs them
    with pytest.raises(DataError, match="pose file missing"):
        OracleScorer(**_kwargs(pil_dense))(batch)


def test_oracle_error_is_the_true_translation_error():
    from activelo_dist.core.se3 import euler_to_rotation, make_se3
    from activelo_dist.model.oracle import pair_errors

    T_gt = np.stack([make_se3(euler_to_rotation(np.array([0.0, 0.0, 0.1])), np.array([1.0, 0.0, 0.0]))] * 2)
    T_pred = T_gt.copy()
    T_pred[1] = T_gt[1] @ make_se3(euler_to_rotation(np.array([0.0, 0.0, np.radians(2.0)])), np.array([0.0, 0.3, 0.0]))
    t, r = pair_errors(T_pred, T_gt)
    np.testing.assert_allclose(t, [0.0, 0.3], atol=1e-12)
    np.testing.assert_allclose(r, [0.0, 2.0], atol=1e-9)
