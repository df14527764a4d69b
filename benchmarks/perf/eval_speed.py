"""Evaluation inference: a net's sequences one at a time against in lockstep (pair k of every
sequence in one forward batch), on the same scans, with the check that the poses are equal.

    python benchmarks/perf/eval_speed.py [--kitti ../shared/data/kitti] [--sequences 00,...,10] [--repeats 3]

The net is freshly initialised with the default model config (the cost per pair does not depend on
the weights, only on how many dense iterations run before the stopping test). Scans are
preprocessed once into a temporary cache first (not timed): evaluation reads them from the cache.
Process CPU time with torch on one thread, so the figure is the work even on a shared machine.
Last stdout line: one JSON object.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.append(str(Path(__file__).resolve().parents[1]))  # benchmarks/: the shared harness
import harness  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--kitti", type=Path, default=Path(__file__).resolve().parents[2].parent / "shared" / "data" / "kitti")
    ap.add_argument("--sequences", default=",".join(f"{i:02d}" for i in range(11)))
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--set", dest="overrides", action="append", default=[], help="config override (repeatable)")
    args = ap.parse_args()

    import numpy as np
    import torch

    from activelo_dist.config import load_config
    from activelo_dist.data.kitti import KittiSequence
    from activelo_dist.data.preprocess import ScanCache, preprocess_params
    from activelo_dist.model.infer import predict_sequence, predict_sequences
    from activelo_dist.model.net import build_model

    torch.set_num_threads(1)
    torch.manual_seed(0)
    cfg = load_config([], args.overrides)
    model = build_model(cfg.model).eval()
    meta = {"preprocess": preprocess_params(cfg.preprocessing).model_dump()}
    root = str(args.kitti)
    seqs = [(root, s) for s in args.sequences.split(",")]
    pairs = sum(KittiSequence(root, s).n_scans - 1 for _, s in seqs)
    with tempfile.TemporaryDirectory(prefix="eval_speed_") as tmp:
        cache = ScanCache(tmp, preprocess_params(cfg.preprocessing), cfg.data.point_columns)
        alone = [predict_sequence(model, meta, r, s, cache) for r, s in seqs]  # fills the cache
        t_alone, t_lock = [], []
        equal = True
        for _ in range(args.repeats):
            t0 = time.process_time()
            alone = [predict_sequence(model, meta, r, s, cache) for r, s in seqs]
            t_alone.append(time.process_time() - t0)
            t0 = time.process_time()
            together = predict_sequences(model, meta, seqs, cache)
            t_lock.append(time.process_time() - t0)
            equal = equal and all(np.array_equal(a, b) for a, b in zip(alone, together, strict=True))
    a, b = statistics.median(t_alone), statistics.median(t_lock)
    out = {"sequences": len(seqs), "pairs": pairs, "n_points": cfg.preprocessing.n_points,
           "one_at_a_time_ms_per_pair": 1e3 * a / pairs, "lockstep_ms_per_pair": 1e3 * b / pairs,
           "lockstep_speedup_x": a / b, "poses_equal": bool(equal)}
    print(f"{pairs} pairs of {len(seqs)} sequences: one at a time {1e3 * a / pairs:.1f} ms/pair, "
          f"lockstep {1e3 * b / pairs:.1f} ms/pair ({a / b:.2f}x), poses equal: {equal}")
    harness.report(out)


if __name__ == "__main__":
    main()
