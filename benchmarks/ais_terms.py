"""Do both terms of Eq. 17 matter? SRL, PIL (raw and normalised) and their combination on a pool.

Scores every pool sequence of a catalog with a checkpoint (in this process, ``max-pairs`` pairs
per sequence, the AIS defaults otherwise), then reports:

- Spearman correlation of each sequence's raw PIL and normalised PIL with its mean predicted
  speed (|t| per frame): raw PIL with Σ ∝ the motion grows with speed² whatever the model does;
- how many of the top-h sequences picked by SRL alone and by PIL alone are also picked by
  SRL + PIL (Eq. 17 as the loop computes it: SRL over its median + the unit-free PIL), for h = 5
  and 10, and the same with the raw PIL (both over their medians);
- the share of sequences whose PIL is below 1e-3 (the net gives the same pose under every
  augmentation).

    python benchmarks/ais_terms.py --catalog POOL/catalog.parquet --checkpoint models/synthetic-benchmark.pt [--max-pairs 8]

Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile

import numpy as np


def spearman(a, b) -> float:
    from scipy.stats import spearmanr

    return float(spearmanr(a, b).statistic)


def top(scores: np.ndarray, h: int) -> set[int]:
    return set(np.argsort(-scores, kind="stable")[:h].tolist())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--catalog", required=True)
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--max-pairs", type=int, default=8)
    ap.add_argument("--cache", default="", help="preprocessed-scan cache root (default: a temporary folder)")
    args = ap.parse_args()

    from activelo_dist.config import load_config
    from activelo_dist.core.ais import sequence_score
    from activelo_dist.data.catalog import read_catalog
    from activelo_dist.model.infer import load_checkpoint
    from activelo_dist.model.scoring import PairScorer, expand_pairs, reduce_pairs

    cfg = load_config([])
    _, meta = load_checkpoint(args.checkpoint)
    cache = args.cache or tempfile.mkdtemp(prefix="activelo-ais-terms-")
    base = {"aug_scale": cfg.ais.aug_scale, "n_augmentations": cfg.ais.n_augmentations,
            "srl_max_residual_m": cfg.ais.srl_max_residual_m}
    scorer = PairScorer(args.checkpoint, cache, meta["preprocess"], {**base, "pil_normalise": "augmentation"})
    table = read_catalog(args.catalog)
    rows = [r for r in table.select(["sequence_id", "root", "split"]).to_pylist() if r["split"] == "pool"]
    if not rows:
        sys.exit(f"{args.catalog}: no pool sequences")
    ids, srl, pil_n, pil_raw, speed = [], [], [], [], []
    for k, r in enumerate(rows):
        pairs = expand_pairs(r["root"], r["sequence_id"], 1, args.max_pairs)
        batch = {key: np.asarray([p[key] for p in pairs]) for key in pairs[0]}
        out = scorer.score_pair_rows(batch)
        red = reduce_pairs(out, r["sequence_id"])
        # the raw PIL of Eq. 16 from the same predictions: var_r + var_t
        raw = float(np.mean(np.asarray(out["var_r"]) + np.asarray(out["var_t"])))
        ids.append(r["sequence_id"])
        srl.append(red["srl"])
        pil_n.append(red["pil"])
        pil_raw.append(raw)
        speed.append(float(np.mean(out["pred_t_m"])))
        print(f"[{k + 1}/{len(rows)}] {r['sequence_id']}: SRL {red['srl']:.4f} m, PIL {red['pil']:.3f} "
              f"(raw {raw:.2e}), |t| {speed[-1]:.2f} m/frame", file=sys.stderr)
    srl, pil_n, pil_raw, speed = map(np.asarray, (srl, pil_n, pil_raw, speed))
    comb = sequence_score(srl, pil_n, cfg.ais.srl_weight, cfg.ais.pil_weight, True, False)  # as the loop scores
    comb_raw = sequence_score(srl, pil_raw, cfg.ais.srl_weight, cfg.ais.pil_weight, True)
    res = {"sequences": len(ids), "pairs_per_sequence": args.max_pairs,
           "spearman_raw_pil_vs_speed": spearman(pil_raw, speed),
           "spearman_norm_pil_vs_speed": spearman(pil_n, speed),
           "spearman_srl_vs_speed": spearman(srl, speed),
           "spearman_srl_vs_norm_pil": spearman(srl, pil_n)}
    for h in (5, 10):
        c = top(comb, h)
        res[f"top{h}_srl_in_combined"] = len(top(srl, h) & c)
        res[f"top{h}_pil_in_combined"] = len(top(pil_n, h) & c)
        res[f"top{h}_srl_in_combined_with_raw_pil"] = len(top(srl, h) & top(comb_raw, h))
        res[f"top{h}_raw_pil_in_combined_with_raw_pil"] = len(top(pil_raw, h) & top(comb_raw, h))
    res["share_pil_below_1e-3"] = float(np.mean(pil_n < 1e-3))
    res["top5_combined"] = [ids[i] for i in sorted(top(comb, 5))]
    print(json.dumps(res))


if __name__ == "__main__":
    main()
