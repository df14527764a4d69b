"""Real heavy snow (WADS): do the net's learned weights reject falling snow, and what motion does it predict?

Reads the ten labelled WADS scans (``../shared/data/wads``, label 110 = falling snow), preprocesses
them exactly as the net's training did (the checkpoint's preprocessing), labels each sampled point
by its nearest raw point, runs consecutive pairs through the net (constant-velocity start) and
reports:

- the mean learned weight (the dense refinement's ``DenseWeight``, last iteration) on sampled
  falling-snow points against the other points, and their ratio (goal <= 0.5); also the
  effective weight in the solve (learned weight x target planarity x the 1 m correspondence gate);
- the predicted per-frame translation against the ~1.34 m/frame straight drive measured by
  point-to-plane ICP on the same scans with the labelled snow removed (computed here too).

    python benchmarks/science/wads_snow.py --checkpoint models/synthetic-benchmark.pt [--wads ../shared/data/wads]

Last line: one JSON object of the figures.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.append(str(Path(__file__).resolve().parents[1]))  # benchmarks/: the shared harness
import harness  # noqa: E402

SNOW = 110


def load_wads(root: Path) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """``[(frame name, xyz [M, 3] float64 (duplicates removed), labels [M] int)]`` in frame order."""
    from activelo_dist.data.synth.calibration import load_wads as load_wads_as_stored

    names = [f.stem for f in sorted((root / "sequences" / "36" / "velodyne").glob("*.bin"))]
    out = []
    for name, (pts, lab) in zip(names, load_wads_as_stored(root), strict=True):
        lab = lab & 0xFFFF
        _, keep = np.unique(pts[:, :3], axis=0, return_index=True)
        keep = np.sort(keep)
        out.append((name, pts[keep, :3].astype(np.float64), lab[keep].astype(np.int64)))
    return out


def icp_motion(src: np.ndarray, tgt: np.ndarray, iters: int = 30) -> np.ndarray:
    """Point-to-plane ICP (open3d, 0.3 m voxels, 1 m max correspondence) of ``src`` onto ``tgt``: ``T_tgt_src``."""
    import open3d as o3d

    def pcd(x):
        p = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(x)).voxel_down_sample(0.3)
        p.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=1.0, max_nn=30))
        return p

    reg = o3d.pipelines.registration
    res = reg.registration_icp(pcd(src), pcd(tgt), 1.0, np.eye(4), reg.TransformationEstimationPointToPlane(),
                               reg.ICPConvergenceCriteria(max_iteration=iters))
    return np.asarray(res.transformation)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--wads", default=str(Path(__file__).resolve().parents[3] / "shared" / "data" / "wads"))
    args = ap.parse_args()
    wads = Path(args.wads)
    if not (wads / "sequences" / "36" / "velodyne").is_dir():
        sys.exit(f"{wads}: no WADS scans (expected sequences/36/velodyne and labels)")

    import torch
    from scipy.spatial import cKDTree

    from activelo_dist.data.preprocess import PreprocessParams, frame_seed, preprocess_scan
    from activelo_dist.model.infer import load_checkpoint, with_tree
    from activelo_dist.model.pairs import dense_batch

    torch.set_num_threads(1)
    model, meta = load_checkpoint(args.checkpoint)
    params = PreprocessParams.from_dict(meta.get("preprocess", {}))
    scans = load_wads(wads)
    prepared = []
    for name, xyz, lab in scans:
        s = preprocess_scan(xyz, **{**params.model_dump(), "seed": frame_seed(params.seed, "wads36", int(name))})
        _, nn = cKDTree(xyz).query(s["xyz"].astype(np.float64))
        s["snow"] = lab[nn] == SNOW
        prepared.append(with_tree(s))

    w_snow, w_rest, t_net, t_icp, snow_share = [], [], [], [], []
    e_snow, e_rest = [], []  # effective weights in the solve: learned weight x target planarity x gate
    T_last = None
    for k in range(len(prepared) - 1):
        tgt, src = prepared[k], prepared[k + 1]
        dense = dense_batch([tgt])
        with torch.no_grad():
            out = model(torch.from_numpy(src["xyz"][None]), torch.from_numpy(tgt["xyz"][None]),
                        torch.from_numpy(src["normals"][None]), torch.from_numpy(tgt["normals"][None]),
                        tgt_dense_xyz=dense.get("tgt_dense_xyz"), tgt_dense_normals=dense.get("tgt_dense_normals"),
                        tgt_trees=dense.get("tgt_trees"),
                        T_init=None if T_last is None else torch.from_numpy(T_last[None]),
                        src_planarity=torch.from_numpy(src["planarity"][None]),
                        tgt_dense_planarity=dense.get("tgt_dense_planarity"))
        T = out["T"][0].numpy()
        T_last = T
        w = out["weights"][-1][0].numpy()  # the finest step's learned weight of every source point
        snow = src["snow"]
        # the gate of the last iteration: the nearest dense target point within dense_max_corr_m
        p_w = src["xyz"].astype(np.float64) @ T[:3, :3].T + T[:3, 3]
        d_nn, i_nn = tgt["tree"].query(p_w)
        gate = (d_nn <= model.params.dense_max_corr_m) * tgt["dense_planarity"][i_nn]
        e_snow.extend((w * gate)[snow].tolist())
        e_rest.extend((w * gate)[~snow].tolist())
        snow_share.append(float(snow.mean()))
        w_snow.extend(w[snow].tolist())
        w_rest.extend(w[~snow].tolist())
        t_net.append(float(np.linalg.norm(T[:3, 3])))
        clean_src = scans[k + 1][1][scans[k + 1][2] != SNOW]
        clean_tgt = scans[k][1][scans[k][2] != SNOW]
        t_icp.append(float(np.linalg.norm(icp_motion(clean_src, clean_tgt)[:3, 3])))
        print(f"pair {scans[k][0]}->{scans[k + 1][0]}: net |t| {t_net[-1]:.3f} m, ICP without snow {t_icp[-1]:.3f} m, "
              f"snow points {int(snow.sum())}/{len(snow)}, weight snow {np.mean(w[snow]) if snow.any() else float('nan'):.3f} "
              f"rest {np.mean(w[~snow]):.3f}")
    ws, wr = float(np.mean(w_snow)) if w_snow else float("nan"), float(np.mean(w_rest))
    res = {
        "pairs": len(t_net),
        "sampled_snow_share": float(np.mean(snow_share)),
        "weight_snow_mean": ws,
        "weight_rest_mean": wr,
        "weight_ratio_snow_to_rest": ws / wr,
        "effective_weight_snow_mean": float(np.mean(e_snow)) if e_snow else float("nan"),
        "effective_weight_rest_mean": float(np.mean(e_rest)),
        "effective_weight_ratio_snow_to_rest": (float(np.mean(e_snow)) / float(np.mean(e_rest))) if e_snow else float("nan"),
        "net_t_per_frame_m": float(np.mean(t_net)),
        "icp_no_snow_t_per_frame_m": float(np.mean(t_icp)),
        "net_minus_icp_t_mean_abs_m": float(np.mean(np.abs(np.array(t_net) - np.array(t_icp)))),
    }
    harness.report(res)


if __name__ == "__main__":
    main()
