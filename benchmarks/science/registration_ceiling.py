"""The ceiling before the learned part: classical point-to-plane ICP on the net's own inputs.

On the real KITTI slice (sequences 01-10, frames 0-4: 40 consecutive pairs), with the net's
preprocessing (60 m crop, 0.3 m voxels, 512-point source sample, dense voxel target):

- ``icp_sample_to_sample``: the project's solver (``model/solver.py``) as plain ICP, hard nearest
  neighbours, 1 m gate, the 512-point source against the target's 512-point sample;
- ``icp_sample_to_dense``: the same against the whole voxelised target (what the net refines against);
  each from the identity and from constant velocity (the previous pair's ground-truth motion
  standing in for the previous prediction; the first pair of a sequence from the identity), for
  several iteration counts;
- ``net``: a checkpoint (``--checkpoint``), constant-velocity start, on the same pairs.

    python benchmarks/science/registration_ceiling.py [--kitti ../shared/data/kitti] [--checkpoint models/synthetic-benchmark.pt]

Mean per-pair translation (m) / rotation (deg) errors, also without sequence 08 (its ground truth
has a vertical drift the scans do not show; docs/evaluation.md). Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.append(str(Path(__file__).resolve().parents[1]))  # benchmarks/: the shared harness
import harness  # noqa: E402

SEQS = ["01", "02", "03", "04", "05", "06", "07", "08", "09", "10"]


def pose_errors(T: np.ndarray, G: np.ndarray) -> tuple[float, float]:
    R = G[:3, :3].T @ T[:3, :3]
    return float(np.linalg.norm(T[:3, 3] - G[:3, 3])), float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))


def icp(src: np.ndarray, tgt: np.ndarray, tgt_n: np.ndarray, T0: np.ndarray, iters: int, max_d: float = 1.0) -> np.ndarray:
    import torch
    from scipy.spatial import cKDTree

    from activelo_dist.model.solver import point_to_plane_step

    tree = cKDTree(tgt)
    T = T0.copy()
    for _ in range(iters):
        p = src @ T[:3, :3].T + T[:3, 3]
        d, i = tree.query(p)
        m = d < max_d
        dT = point_to_plane_step(torch.tensor(p[m][None]), torch.tensor(tgt[i[m]][None]), torch.tensor(tgt_n[i[m]][None]))
        T = dT[0].numpy() @ T
    return T


def summary(errs: list[tuple[str, float, float]]) -> dict:
    e = np.array([x[1:] for x in errs])
    no8 = np.array([x[0] != "08" for x in errs])
    return {"t_m": float(e[:, 0].mean()), "r_deg": float(e[:, 1].mean()),
            "t_m_no08": float(e[no8, 0].mean()), "r_deg_no08": float(e[no8, 1].mean())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kitti", default=str(Path(__file__).resolve().parents[3] / "shared" / "data" / "kitti"))
    ap.add_argument("--checkpoint", default="")
    ap.add_argument("--iterations", default="2,5,10,30")
    args = ap.parse_args()
    root = Path(args.kitti)
    if not (root / "poses").is_dir():
        sys.exit(f"{root}: no KITTI poses folder (point --kitti at a KITTI odometry root)")

    from activelo_dist.core.se3 import se3_inverse
    from activelo_dist.data.kitti import KittiSequence
    from activelo_dist.data.preprocess import PreprocessParams, ScanCache

    params = PreprocessParams()
    model = None
    if args.checkpoint:
        from activelo_dist.model.infer import load_checkpoint

        model, meta = load_checkpoint(args.checkpoint)
        params = PreprocessParams.from_dict(meta.get("preprocess", {}))
    cache = ScanCache(Path(tempfile.mkdtemp(prefix="activelo-ceiling-")), params)
    pairs = []  # (seq, src scan, tgt scan, T_gt, first pair of its sequence)
    for s in SEQS:
        P = KittiSequence(root, s).poses
        for i in range(4):
            pairs.append((s, cache.get(root, s, i + 1), cache.get(root, s, i), se3_inverse(P[i]) @ P[i + 1], i == 0))

    out: dict = {"pairs": len(pairs), "n_points": params.n_points}
    for target in ("sample", "dense"):
        for iters in [int(x) for x in args.iterations.split(",")]:
            for init in ("identity", "cv"):
                errs = []
                for k, (s, src, tgt, G, first) in enumerate(pairs):
                    T0 = pairs[k - 1][3] if (init == "cv" and not first) else np.eye(4)
                    tx, tn = (tgt["dense_xyz"], tgt["dense_normals"]) if target == "dense" else (tgt["xyz"], tgt["normals"])
                    T = icp(src["xyz"].astype(np.float64), tx.astype(np.float64), tn.astype(np.float64), T0, iters)
                    errs.append((s, *pose_errors(T, G)))
                r = summary(errs)
                key = f"icp_sample_to_{target}_{init}_{iters}it"
                print(f"{key:40s} {r['t_m']:.3f} m {r['r_deg']:.3f} deg | without 08 {r['t_m_no08']:.3f} m {r['r_deg_no08']:.3f} deg",
                      file=sys.stderr)
                out.update({f"{key}_{k}": v for k, v in r.items()})
    if model is not None:
        import torch

        from activelo_dist.model.infer import predict_pair, with_tree

        torch.set_num_threads(1)
        errs, T_last = [], None
        for s, src, tgt, G, first in pairs:
            T = predict_pair(model, src["xyz"], tgt["xyz"], src["normals"], tgt["normals"], with_tree(tgt),
                             None if first else T_last, src.get("planarity"))
            T_last = T
            errs.append((s, *pose_errors(T, G)))
        r = summary(errs)
        print(f"{'net (constant velocity)':40s} {r['t_m']:.3f} m {r['r_deg']:.3f} deg | without 08 {r['t_m_no08']:.3f} m "
              f"{r['r_deg_no08']:.3f} deg", file=sys.stderr)
        out.update({f"net_{k}": v for k, v in r.items()})
    harness.report(out)


if __name__ == "__main__":
    main()
