"""How much of a model's pose error can training on a sequence remove? Its error, split at the loss's minimum.

A net trained on the unsupervised loss moves its prediction toward the loss's minimum, not toward
the truth. For frame pairs of each sequence (ground truth needed: this is a diagnostic), the script
predicts the pose with a checkpoint (from the identity, as AIS scoring does), minimises the
training loss starting there (``activelo_dist.model.loss_minimum.minimise``: Gauss-Newton on the loss's own terms) and
reports per sequence:

- ``e_pred``: the prediction's error against the truth (what the ``oracle`` strategy ranks by);
- ``e_min``: the error of the loss minimum near the prediction (what training there can reach);
- ``learnable = e_pred - e_min``: the error training on the sequence can remove (needs the truth);
- ``gap``: the prediction's distance from the loss minimum (no ground truth: it is computable on an
  unlabelled pool);
- ``srl_drop``: the mean Huber point-to-plane loss at the prediction minus at the minimum (no truth).

and the top ``--top`` sequences by each, with the ``--by`` column (scene type by default), so that
one can see whether the sequences with the largest error are the ones training can fix.

    python benchmarks/science/learnable_error.py --checkpoint CKPT --catalog POOL/catalog.parquet \
        --split pool --exclude kitti00,kitti02 --pairs-per-sequence 4 --config configs/benchmark.yaml

Errors are translation norms [m] (rotations are reported as well). Last line: one JSON object with
the top lists' share of each ``--by`` value and Spearman correlations between the rankings.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.append(str(Path(__file__).resolve().parents[1]))  # benchmarks/: the shared harness
sys.path.append(str(Path(__file__).resolve().parent))
import harness  # noqa: E402
from loss_minimum import pose_error  # noqa: E402

from activelo_dist.model.loss_minimum import minimise  # noqa: E402


def huber_loss(T: np.ndarray, src: np.ndarray, tree, tq: np.ndarray, tn: np.ndarray, tp, delta: float, gate: float,
               sp=None) -> float:
    """The mean Huber point-to-plane loss of ``src`` moved by ``T`` (gated points cost the constant),
    weighted as the training loss weights it."""
    import torch

    from activelo_dist.model.loss import huber

    p = src @ T[:3, :3].T + T[:3, 3]
    d, i = tree.query(p)
    r = np.abs(((p - tq[i]) * tn[i]).sum(1))
    r = np.where(d <= gate, r, gate)  # beyond the gate: the loss's constant, Huber(gate)
    h = huber(torch.from_numpy(r), delta).numpy()
    w = tp[i] if tp is not None else np.ones(len(p))
    if sp is not None:
        w = w * sp
    return float((w * h).sum() / max(w.sum(), 1e-12))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--catalog", required=True)
    ap.add_argument("--split", default="pool")
    ap.add_argument("--exclude", default="", help="comma-separated sequence ids to leave out (the training set)")
    ap.add_argument("--pairs-per-sequence", type=int, default=4)
    ap.add_argument("--top", type=int, default=8)
    ap.add_argument("--by", default="scene")
    ap.add_argument("--config", default=None)
    ap.add_argument("--set", action="append", default=[], help="config override KEY=VALUE")
    ap.add_argument("--out", default=None, help="write the per-sequence table here (JSON)")
    args = ap.parse_args()

    from activelo_dist.config import LossParams, NetParams, load_config
    from activelo_dist.data.catalog import read_catalog
    from activelo_dist.data.preprocess import ScanCache, preprocess_params
    from activelo_dist.model.infer import load_checkpoint, predict_scans
    from activelo_dist.model.pairs import PairLoader, strided, training_pairs

    cfg = load_config(args.config, overrides=args.set)
    cat = read_catalog(args.catalog)
    rows = cat.to_pylist()
    excl = {s for s in args.exclude.split(",") if s}
    ids = [r["sequence_id"] for r in rows if r.get("split") == args.split and r["sequence_id"] not in excl]
    if not ids:
        raise SystemExit(f"{args.catalog}: no {args.split!r} sequence left after --exclude")
    if args.by not in cat.column_names:
        raise SystemExit(f"{args.catalog}: --by {args.by!r} is not a column (columns: {', '.join(cat.column_names)})")
    group = {r["sequence_id"]: str(r.get(args.by) or "all") for r in rows}
    model, _ = load_checkpoint(args.checkpoint)
    loader = PairLoader(ScanCache(None, preprocess_params(cfg.preprocessing), cfg.data.point_columns), NetParams(), 4096)
    lp = LossParams.of(cfg.train)
    delta, gate = lp.huber_delta_m, lp.max_corr_dist_m

    table = []
    for n, sid in enumerate(ids):
        pairs = [p for p in training_pairs(cat, [sid], 1, args.pairs_per_sequence, cfg.data.point_columns)
                 if np.isfinite(np.asarray(p["T_gt"], dtype=float)).all()]
        if not pairs:
            print(f"{sid}: no pair with ground truth, skipped", file=sys.stderr)
            continue
        srcs = [loader.scan(p["root"], sid, p["frame_src"]) for p in pairs]
        tgts = [loader.scan(p["root"], sid, p["frame_tgt"]) for p in pairs]
        P_all = predict_scans(model, srcs, tgts)
        acc = []
        for p, s, t, P in zip(pairs, srcs, tgts, P_all, strict=True):
            G = np.asarray(p["T_gt"], dtype=np.float64).reshape(4, 4)
            src = (strided(s["dense_xyz"], lp.loss_source_points) if lp.loss_source_points else s["xyz"]).astype(np.float64)
            tq, tn = t["dense_xyz"].astype(np.float64), t["dense_normals"].astype(np.float64)
            tp = t["dense_planarity"].astype(np.float64) if lp.planarity_weighted else None
            sp = (strided(s["dense_planarity"], lp.loss_source_points).astype(np.float64)
                  if lp.source_planarity_weighted and lp.loss_source_points else None)
            M = minimise(P.copy(), src, t["tree"], tq, tn, tp, delta, gate, sp=sp)
            ep, em, gp = pose_error(P, G), pose_error(M, G), pose_error(P, M)
            drop = (huber_loss(P, src, t["tree"], tq, tn, tp, delta, gate, sp)
                    - huber_loss(M, src, t["tree"], tq, tn, tp, delta, gate, sp))
            acc.append((*ep, *em, *gp, drop))
        a = np.asarray(acc).mean(0)
        table.append({"sequence_id": sid, "group": group[sid], "n_pairs": len(acc),
                      "e_pred_m": a[0], "e_pred_deg": a[1], "e_min_m": a[2], "e_min_deg": a[3],
                      "gap_m": a[4], "gap_deg": a[5], "srl_drop": a[6], "learnable_m": a[0] - a[2]})
        print(f"{n + 1}/{len(ids)} {sid} ({group[sid]}): e_pred {a[0]:.4f} m, e_min {a[2]:.4f} m, gap {a[4]:.4f} m",
              file=sys.stderr, flush=True)

    if args.out:
        Path(args.out).write_text(json.dumps(table, indent=1))
    keys = {"oracle": "e_pred_m", "learnable": "learnable_m", "gap": "gap_m", "srl_drop": "srl_drop"}
    figures: dict[str, float] = {}
    groups = sorted({r["group"] for r in table})
    for name, key in keys.items():
        top = sorted(table, key=lambda r: -r[key])[: args.top]
        print(f"top {args.top} by {name} ({key}): " + ", ".join(f"{r['sequence_id']}[{r['group']}]" for r in top))
        for g in groups:
            figures[f"top{args.top}_{name}_{g}_share"] = round(sum(r["group"] == g for r in top) / len(top), 3)
    from scipy.stats import spearmanr

    vals = {name: np.asarray([r[key] for r in table]) for name, key in keys.items()}
    names = list(keys)
    for i, x in enumerate(names):
        for y in names[i + 1:]:
            figures[f"spearman_{x}_{y}"] = round(float(spearmanr(vals[x], vals[y])[0]), 3)
    for g in groups:
        mine = [r for r in table if r["group"] == g]
        for key in ("e_pred_m", "e_min_m", "gap_m", "learnable_m"):
            figures[f"{g}_{key}_mean"] = round(float(np.mean([r[key] for r in mine])), 5)
    figures["n_sequences"] = len(table)
    harness.report(figures)


if __name__ == "__main__":
    main()
