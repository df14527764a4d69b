"""`activelo data trajectories`: estimates beside the ground truth, recorded in the catalog, used by ITSS."""

import numpy as np
import pytest
from helpers import straight_trajectory, write_fake_sequence

from activelo_dist.config import load_config
from activelo_dist.core.se3 import se3_exp
from activelo_dist.data.catalog import build_catalog, read_catalog, write_catalog
from activelo_dist.data.kitti import KittiSequence, load_poses_file
from activelo_dist.data.trajectories import frame_poses, write_estimate
from activelo_dist.errors import ConfigError


def test_frame_poses_fill_gaps_on_se3_and_hold_before_the_first_scan():
    xi = np.array([1.0, 0.2, 0.0, 0.0, 0.0, 0.1])
    frames = np.array([2, 3, 6])
    T = np.stack([se3_exp(xi * f) for f in frames])
    out = frame_poses(frames, T)
    assert out.shape == (7, 4, 4)
    np.testing.assert_allclose(out[0], T[0])
    np.testing.assert_allclose(out[1], T[0])
    for f in (2, 3, 4, 5, 6):  # a constant twist: the geodesic is the motion itself
        np.testing.assert_allclose(out[f], se3_exp(xi * f), atol=1e-12)


def test_estimate_is_written_beside_the_ground_truth_never_over_it(tmp_path):
    write_fake_sequence(tmp_path, "a", n_frames=5)
    gt = (tmp_path / "poses" / "a.txt").read_bytes()
    T = straight_trajectory(5)
    T[:, 0, 3] *= 2.0
    path = write_estimate(tmp_path, "a", "kiss-icp", T)
    assert path == tmp_path / "poses_est" / "kiss-icp" / "a.txt"
    assert (tmp_path / "poses" / "a.txt").read_bytes() == gt
    np.testing.assert_allclose(load_poses_file(path)[:, :3, 3], T[:, :3, 3], atol=1e-8)
    seq = KittiSequence(tmp_path, "a")
    assert seq.trajectory("auto")[1] == "gt" and seq.trajectory("estimated")[1] == "estimated:kiss-icp"


def test_method_and_checkpoint_checked(tmp_path):
    from activelo_dist.pipeline.trajectories_job import make_predictor

    cfg = load_config(None, [f"storage.root={tmp_path}"])
    with pytest.raises(ConfigError, match="--method 'orb': expected one of"):
        make_predictor(cfg, "orb", None)
    with pytest.raises(ConfigError, match="--method net needs --checkpoint"):
        make_predictor(cfg, "net", None)


@pytest.mark.ray
def test_kiss_icp_trajectories_of_a_poseless_pool_on_ray(ray_local, tmp_path):
    """Real KITTI scans with the pose file removed: KISS-ICP's trajectory, one Ray task per sequence,
    recorded in the catalog; the sequence with ground truth is left alone."""
    from pathlib import Path

    from activelo_dist.pipeline.trajectories_job import estimate_trajectories

    kitti = Path(__file__).resolve().parents[2] / "shared" / "data" / "kitti"
    if not (kitti / "sequences" / "00").is_dir():
        pytest.skip(f"{kitti} not found (the shared KITTI slice sits beside the repository)")
    import shutil

    for sid in ("00", "01"):
        shutil.copytree(kitti / "sequences" / sid, tmp_path / "sequences" / sid)
        (tmp_path / "poses").mkdir(exist_ok=True)
        lines = (kitti / "poses" / f"{sid}.txt").read_text().splitlines()
        n = KittiSequence(tmp_path, sid).n_scans
        (tmp_path / "poses" / f"{sid}.txt").write_text("\n".join(lines[:n]) + "\n")
    gt01 = (tmp_path / "poses" / "01.txt").read_text()
    (tmp_path / "poses" / "00.txt").unlink()
    cat = write_catalog(build_catalog(tmp_path), tmp_path / "catalog.parquet")
    cfg = load_config(None, [f"storage.root={tmp_path / 'run'}"])
    res = estimate_trajectories(cfg, cat, "kiss-icp")
    assert res["n_estimated"] == 1 and res["n_failed"] == 0 and res["n_skipped"] == 1
    t = read_catalog(cat)
    assert t.column("pose_source").to_pylist() == ["estimated:kiss-icp", "gt"]
    assert (tmp_path / "poses" / "01.txt").read_text() == gt01 and not (tmp_path / "poses" / "00.txt").exists()
    T_est, src = KittiSequence(tmp_path, "00").trajectory("auto")
    assert src == "estimated:kiss-icp"
    T_gt = KittiSequence(kitti, "00").poses[: len(T_est)]
    # KISS-ICP (our default config, no deskew) on these 5 real KITTI 00 scans travels 2.86 m for the
    # ground truth's 3.44 m (0.83; on 05 it is 0.99): a real trajectory, short of the truth, not a copy
    d_est = np.linalg.norm(np.diff(T_est[:, :3, 3], axis=0), axis=1).sum()
    d_gt = np.linalg.norm(np.diff(T_gt[:, :3, 3], axis=0), axis=1).sum()
    assert d_gt > 1.0 and 0.75 < d_est / d_gt < 1.05, (d_est, d_gt)
    assert t.column("length_m")[0].as_py() == pytest.approx(d_est)


def test_net_trajectories_in_process(tmp_path):
    """--method net: a checkpoint's trajectory of each pose-less sequence (an untrained net here:
    the wiring, file and catalog, not the accuracy)."""
    import torch

    from activelo_dist.model.net import build_model, model_params
    from activelo_dist.pipeline.train import make_optimizer, save_checkpoint
    from activelo_dist.pipeline.trajectories_job import estimate_trajectories

    pool = tmp_path / "pool"
    for i, sid in enumerate(("a", "b")):
        write_fake_sequence(pool, sid, n_frames=4, n_points=300, seed=i)
    (pool / "poses" / "a.txt").unlink()
    cat = write_catalog(build_catalog(pool), pool / "catalog.parquet")
    cfg = load_config(None, [f"storage.root={tmp_path / 'run'}", "preprocessing.n_points=128"])
    torch.manual_seed(0)
    model = build_model(cfg.model)
    (tmp_path / "ckpt").mkdir()
    ckpt = save_checkpoint(tmp_path / "ckpt", model, make_optimizer(model, 1e-3, (0.9, 0.99)), model_params(cfg.model),
                           {}, 1, [])
    res = estimate_trajectories(cfg, cat, "net", ckpt, use_ray=False)
    assert (res["n_estimated"], res["n_failed"], res["n_skipped"]) == (1, 0, 1), res
    T = load_poses_file(pool / "poses_est" / "net" / "a.txt")
    assert T.shape == (4, 4, 4) and np.all(np.isfinite(T)) and np.allclose(T[0], np.eye(4))
    assert read_catalog(cat).column("pose_source").to_pylist() == ["estimated:net", "gt"]
