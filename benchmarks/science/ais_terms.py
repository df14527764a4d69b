"""Do both terms of Eq. 17 act? SRL and PIL, with and without the dense refinement on the augmented passes.

Scores every pool sequence of a catalog with a checkpoint (in this process, ``--max-pairs`` pairs
per sequence, the AIS settings of ``--config`` otherwise) twice: the c augmented passes with the
net's dense refinement (``ais.pil_dense: true``) and without it (``false``). The original pass,
hence SRL and the augmentations, are the same in both. Per variant it reports:

- the share of sequences whose PIL is below the resolution floor (``ais.pil_floor``);
- Kendall τ(SRL, PIL) (PIL floored) and Spearman of PIL with the model's true translation error
  on the same pairs (ground truth, read here for the evidence only; AIS never reads it) and with
  the sequence's snow rate;
- for h = 5 and 10: |top-h(SRL) ∩ top-h(PIL)|, |top-h(ActiveLO) ∖ top-h(SRL)| and
  |top-h(ActiveLO) ∖ top-h(PIL)|, with ActiveLO = Eq. 17 as the loop computes it
  (``pipeline/strategies.eq17``).

    python benchmarks/science/ais_terms.py --catalog POOL/catalog.parquet --checkpoint models/synthetic-benchmark.pt \
        [--config configs/benchmark.yaml] [--max-pairs 8]

Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.append(str(Path(__file__).resolve().parents[1]))  # benchmarks/: the shared harness
import harness  # noqa: E402


def spearman(a, b) -> float:
    from scipy.stats import spearmanr

    a, b = np.asarray(a, float), np.asarray(b, float)
    ok = np.isfinite(a) & np.isfinite(b)
    return float(spearmanr(a[ok], b[ok]).statistic)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--catalog", required=True)
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--config", default="", help="YAML whose ais section is used (default: the defaults)")
    ap.add_argument("--max-pairs", type=int, default=8)
    ap.add_argument("--cache", default="", help="preprocessed-scan cache root (default: a temporary folder)")
    args = ap.parse_args()

    from activelo_dist.config import PairScoring, load_config
    from activelo_dist.data.catalog import read_catalog
    from activelo_dist.model.infer import load_checkpoint
    from activelo_dist.model.oracle import ground_truth_pairs, pair_errors
    from activelo_dist.model.scoring import PairScorer, expand_pairs, reduce_pairs
    from activelo_dist.pipeline.strategies import eq17, top_h

    cfg = load_config([args.config] if args.config else [])
    ais = cfg.ais
    _, meta = load_checkpoint(args.checkpoint)
    cache = args.cache or tempfile.mkdtemp(prefix="activelo-ais-terms-")
    base = PairScoring.of(ais).model_dump()
    scorers = {v: PairScorer(args.checkpoint, cache, meta["preprocess"], {**base, "pil_dense": v == "dense"},
                             pairs_per_forward=ais.batch_size) for v in ("dense", "no_dense")}
    table = read_catalog(args.catalog)
    rows = [r for r in table.select(["sequence_id", "root", "split", "snow_rate"]).to_pylist() if r["split"] == "pool"]
    if not rows:
        sys.exit(f"{args.catalog}: no pool sequences")
    ids, snow, err = [], [], []
    srl: dict[str, list] = {v: [] for v in scorers}
    pil: dict[str, list] = {v: [] for v in scorers}
    wall = dict.fromkeys(scorers, 0.0)
    for k, r in enumerate(rows):
        pairs = expand_pairs(r["root"], r["sequence_id"], ais.pair_stride, args.max_pairs)
        batch = {key: np.asarray([p[key] for p in pairs]) for key in pairs[0]}
        for v, sc in scorers.items():
            t0 = time.perf_counter()
            red = reduce_pairs(sc.score_pair_rows(batch), r["sequence_id"])
            wall[v] += time.perf_counter() - t0
            srl[v].append(red["srl"])
            pil[v].append(red["pil"])
        T_pred = scorers["dense"].predict_pair_rows(batch)
        t_err, _ = pair_errors(T_pred, ground_truth_pairs(r["root"], r["sequence_id"], batch["frame_i"], batch["frame_j"]))
        ids.append(r["sequence_id"])
        snow.append(float(r["snow_rate"] or 0.0))
        err.append(float(np.mean(t_err)))
        print(f"[{k + 1}/{len(rows)}] {r['sequence_id']}: SRL {srl['dense'][-1]:.4f} m, PIL dense "
              f"{pil['dense'][-1]:.2e} / no dense {pil['no_dense'][-1]:.2e}, true t err {err[-1]:.3f} m",
              file=sys.stderr)
    from scipy.stats import kendalltau

    res: dict = {"sequences": len(ids), "pairs_per_sequence": args.max_pairs, "n_augmentations": ais.n_augmentations,
                 "pil_floor": ais.pil_floor, "checkpoint": args.checkpoint,
                 "spearman_srl_vs_true_t_err": spearman(srl["dense"], err)}
    for v in scorers:
        s, p = np.asarray(srl[v]), np.asarray(pil[v])
        pf = np.maximum(p, ais.pil_floor)
        out = {"share_pil_below_floor": float(np.mean(p < ais.pil_floor)),
               "pil_median": float(np.median(p)), "pil_p90": float(np.quantile(p, 0.9)),
               "kendall_tau_srl_pil": float(kendalltau(s, pf).statistic),
               "spearman_pil_vs_true_t_err": spearman(pf, err), "spearman_pil_vs_snow_rate": spearman(pf, snow),
               "scoring_wall_s": wall[v]}
        comb = eq17(s, p, ais.srl_weight, ais.pil_weight, ais.pil_floor)
        s_rank, p_rank = eq17(s, p, 1, 0, ais.pil_floor), eq17(s, p, 0, 1, ais.pil_floor)
        for h in (5, 10):
            a, ts, tp = top_h(ids, comb, h), top_h(ids, s_rank, h), top_h(ids, p_rank, h)
            out[f"top{h}_srl_and_pil"] = len(ts & tp)
            out[f"top{h}_activelo_not_in_srl"] = len(a - ts)
            out[f"top{h}_activelo_not_in_pil"] = len(a - tp)
        out["top5_activelo"] = sorted(top_h(ids, comb, 5))
        res[v] = out
    harness.report(res)


if __name__ == "__main__":
    main()
