"""Where does the training loss have its minimum? The distance of the loss's minimiser from the true pose.

A net trained long enough on a loss predicts the pose that minimises it, so the loss's own minimum
is the ceiling of unsupervised training. For frame pairs of a catalog with ground truth, this
script starts at the true pose, minimises the finest-level training loss over the pose (Gauss-Newton
on the loss's own terms: nearest target point, point-to-plane residual, Huber, the correspondence
gate, the planarity weights; re-linearised until the step is below 1e-7 m / 1e-9 rad) and reports
how far the minimiser lies from the truth (and its error along the true motion, as a share of the
motion: ``along``, negative where the loss shrinks the motion; and its signed ``pitch``, the rotation
error about the sensor's lateral axis), per domain (or per any catalog column: ``--by scene``), for:

- ``loss``: the training loss as configured (``train.planarity_weighted``,
  ``train.source_planarity_weighted``, ``train.loss_source_points``, ``train.huber_delta_m``,
  ``train.max_corr_dist_m``, ``train.redescend_scale_m``);
- ``unweighted_sample``: the loss before (every term counts alike, at the net's own 512-point
  sample, Huber 0.1 m), on the same pairs.

    python benchmarks/science/loss_minimum.py --catalog POOL/catalog.parquet --split pool --pairs-per-sequence 2

Preprocessing is the config's (``--set`` overrides it); scans are prepared in memory. Last line: one
JSON object, ``<variant>_<domain>_dt_m`` / ``_dr_deg`` / ``_along_pct`` / ``_pitch_mdeg`` (means) and ``_n`` (``<domain>`` is the ``--by``
column's value).
"""

from __future__ import annotations

import argparse
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

sys.path.append(str(Path(__file__).resolve().parents[1]))  # benchmarks/: the shared harness
import harness  # noqa: E402

from activelo_dist.model.loss_minimum import minimise  # noqa: E402


def without_label(root: str, sequence_id: str, frame: int, label: int, cfg) -> dict:
    """A scan prepared (in memory) from its raw points minus those of ``label``, with its dense k-d tree."""
    from scipy.spatial import cKDTree

    from activelo_dist.data.kitti import read_scan
    from activelo_dist.data.preprocess import preprocess_params, preprocess_scan

    seq = Path(root) / "sequences" / sequence_id
    pts = read_scan(seq / "velodyne" / f"{frame:06d}.bin", cfg.data.point_columns)
    lab_file = seq / "labels" / f"{frame:06d}.label"
    if not lab_file.is_file():
        raise SystemExit(f"{lab_file}: no labels for --drop-label")
    lab = np.fromfile(lab_file, dtype=np.uint32) & 0xFFFF
    if len(lab) != len(pts):
        raise SystemExit(f"{lab_file}: {len(lab)} labels for {len(pts)} points")
    out = preprocess_scan(pts[lab != label], **preprocess_params(cfg.preprocessing).model_dump())
    return {**out, "tree": cKDTree(out["dense_xyz"])}


def along_motion(T: np.ndarray, G: np.ndarray) -> float:
    """The translation error along the true motion, as a share of it (negative: the motion shrinks)."""
    t = G[:3, 3]
    return float((T[:3, 3] - t) @ t / max(float(t @ t), 1e-12))


def pitch_error(T: np.ndarray, G: np.ndarray) -> float:
    """The signed rotation error about the sensor's lateral axis (y), degrees."""
    from scipy.spatial.transform import Rotation

    return float(np.degrees(Rotation.from_matrix((np.linalg.inv(G) @ T)[:3, :3]).as_rotvec()[1]))


def pose_error(T: np.ndarray, G: np.ndarray) -> tuple[float, float]:
    E = np.linalg.inv(G) @ T
    c = np.clip((np.trace(E[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.linalg.norm(E[:3, 3])), float(np.degrees(np.arccos(c)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--catalog", required=True)
    ap.add_argument("--split", default=None, help="catalog split to use (default: every sequence)")
    ap.add_argument("--sequences", nargs="*", default=None)
    ap.add_argument("--pairs-per-sequence", type=int, default=2)
    ap.add_argument("--config", default=None)
    ap.add_argument("--set", action="append", default=[], help="config override KEY=VALUE")
    ap.add_argument("--by", default="domain", help="catalog column to group the pairs by (default: domain)")
    ap.add_argument("--drop-label", type=int, default=None,
                    help="prepare the scans without the raw points of this semantic label (the sequence's "
                         "labels/<frame>.label, SemanticKITTI layout; 110 = falling snow), both source and target")
    ap.add_argument("--points", choices=("all", "ground", "above-ground"), default="all",
                    help="the source points whose terms count: all, the ground only (below the scan's 5th "
                         "height percentile + 0.3 m) or everything above it")
    ap.add_argument("--per-pair", action="store_true",
                    help="also print one line per pair for the configured loss: the group, sequence, frames, the true "
                         "motion's length and pitch, and the minimiser's pitch error and along share")
    args = ap.parse_args()

    from activelo_dist.config import LossParams, NetParams, load_config
    from activelo_dist.data.catalog import read_catalog
    from activelo_dist.data.preprocess import ScanCache, preprocess_params
    from activelo_dist.model.pairs import PairLoader, strided, training_pairs

    cfg = load_config(args.config, overrides=args.set)
    cat = read_catalog(args.catalog)
    rows = cat.to_pylist()
    ids = [r["sequence_id"] for r in rows if (args.split is None or r.get("split") == args.split)
           and (not args.sequences or r["sequence_id"] in args.sequences)]
    if not ids:
        raise SystemExit(f"{args.catalog}: no sequence matches --split {args.split} --sequences {args.sequences}")
    if args.by not in cat.column_names:
        raise SystemExit(f"{args.catalog}: --by {args.by!r} is not a column (columns: {', '.join(cat.column_names)})")
    group = {r["sequence_id"]: str(r.get(args.by) or "all") for r in rows}
    pairs = [p for p in training_pairs(cat, ids, 1, args.pairs_per_sequence, cfg.data.point_columns)
             if np.isfinite(np.asarray(p["T_gt"], dtype=float)).all()]
    if not pairs:
        raise SystemExit(f"{args.catalog}: the selected sequences have no pair with ground truth")
    loader = PairLoader(ScanCache(None, preprocess_params(cfg.preprocessing), cfg.data.point_columns),
                        NetParams(), 4096)
    lp = LossParams.of(cfg.train)
    variants = {
        "loss": (lp.planarity_weighted, lp.loss_source_points, lp.huber_delta_m, lp.max_corr_dist_m,
                 lp.source_planarity_weighted, lp.redescend_scale_m),
        "unweighted_sample": (False, 0, 0.1, lp.max_corr_dist_m, False, 0.0),
    }
    errs: dict[tuple[str, str], list[tuple[float, float, float]]] = defaultdict(list)
    for k, pr in enumerate(pairs):
        if args.drop_label is None:
            s = loader.scan(pr["root"], pr["sequence_id"], pr["frame_src"])
            t = loader.scan(pr["root"], pr["sequence_id"], pr["frame_tgt"])
        else:
            s, t = (without_label(pr["root"], pr["sequence_id"], f, args.drop_label, cfg)
                    for f in (pr["frame_src"], pr["frame_tgt"]))
        G = np.asarray(pr["T_gt"], dtype=np.float64).reshape(4, 4)
        tq, tn = t["dense_xyz"].astype(np.float64), t["dense_normals"].astype(np.float64)
        for name, (planar, points, delta, gate, src_planar, redescend) in variants.items():
            src = (strided(s["dense_xyz"], points) if points else s["xyz"]).astype(np.float64)
            tp = t["dense_planarity"].astype(np.float64) if planar else None
            sp = strided(s["dense_planarity"], points).astype(np.float64) if src_planar and points else None
            if args.points != "all":
                ground = src[:, 2] < np.quantile(src[:, 2], 0.05) + 0.3
                keep = ground if args.points == "ground" else ~ground
                src, sp = src[keep], (None if sp is None else sp[keep])
            Tm = minimise(G.copy(), src, t["tree"], tq, tn, tp, delta, gate, sp=sp, redescend=redescend)
            along, pitch = along_motion(Tm, G), pitch_error(Tm, G)
            errs[(name, group[pr["sequence_id"]])].append((*pose_error(Tm, G), along, pitch))
            if args.per_pair and name == "loss":
                print(f"pair {group[pr['sequence_id']]} {pr['sequence_id']} {pr['frame_src']}->{pr['frame_tgt']} "
                      f"|t| {np.linalg.norm(G[:3, 3]):.3f} m true pitch {1000 * pitch_error(G, np.eye(4)):.2f} mdeg "
                      f"pitch error {1000 * pitch:.2f} mdeg along {100 * along:.3f} %")
        if (k + 1) % 20 == 0 or k + 1 == len(pairs):
            print(f"{k + 1}/{len(pairs)} pairs", file=sys.stderr, flush=True)

    figures: dict[str, float] = {}
    print(f"{'variant':<20} {args.by:<10} {'pairs':>5} {'dt mean [m]':>12} {'dr mean [deg]':>14} {'dt median':>10} "
          f"{'dr median':>10} {'along [%]':>10} {'pitch [mdeg]':>13}")
    for (name, dom), e in sorted(errs.items()):
        a = np.asarray(e)
        print(f"{name:<20} {dom:<10} {len(a):>5} {a[:, 0].mean():>12.4f} {a[:, 1].mean():>14.4f} "
              f"{np.median(a[:, 0]):>10.4f} {np.median(a[:, 1]):>10.4f} {100 * a[:, 2].mean():>10.3f} {1000 * a[:, 3].mean():>13.2f}")
        figures[f"{name}_{dom}_dt_m"] = round(float(a[:, 0].mean()), 5)
        figures[f"{name}_{dom}_dr_deg"] = round(float(a[:, 1].mean()), 5)
        figures[f"{name}_{dom}_along_pct"] = round(float(100 * a[:, 2].mean()), 4)
        figures[f"{name}_{dom}_pitch_mdeg"] = round(float(1000 * a[:, 3].mean()), 3)
        figures[f"{name}_{dom}_n"] = len(a)
    harness.report(figures)


if __name__ == "__main__":
    main()
