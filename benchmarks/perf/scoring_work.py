"""The AIS scoring work per sequence in one process, as one scoring actor does it: cold cache
(the scans read and preprocessed, the cache written) and warm cache (read back), on the tiny
sequences of ``pool_scale.py`` (``data/synth/replicated.py``). No Ray: CPU seconds of this process (torch on one thread), so
the figure is the work itself even when other jobs share the cores.

    python benchmarks/perf/scoring_work.py --work /tmp/scoring_work

The settings are the 10^5 scoring benchmark's (``ais.max_pairs_per_sequence=1``,
``ais.n_augmentations=2``, ``preprocessing.n_points=256``, ``ais.batch_size=64``, an untrained
net) unless ``--set`` overrides them. ``--batches`` batches of ``ais.batch_size`` sequences are
scored cold, then each twice warm; the medians over batches are printed. To compare two
versions side by side, run the script alternately against each checkout (``PYTHONPATH=<other
checkout> python benchmarks/perf/scoring_work.py ...``; the JSON names the package it imported).
The last stdout line is one JSON object.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import pool_scale  # noqa: E402  (the config and the checkpoint of the scale benchmark)

from activelo_dist.data.synth.replicated import make_pool  # noqa: E402

sys.path.append(str(Path(__file__).resolve().parents[1]))  # benchmarks/: the shared harness
import harness  # noqa: E402

DEFAULTS = ["ais.max_pairs_per_sequence=1", "ais.n_augmentations=2", "preprocessing.n_points=256", "ais.batch_size=64"]


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", type=Path, required=True, help="folder for the pool, catalog and checkpoint (reused)")
    ap.add_argument("--batches", type=int, default=4)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override")
    args = ap.parse_args(argv)

    import activelo_dist
    from activelo_dist.data.catalog import read_catalog
    from activelo_dist.model.scoring import SequenceScorer
    from activelo_dist.pipeline.scoring import scorer_kwargs

    work = args.work
    cfg = pool_scale._config(work, DEFAULTS + args.set)
    per_batch = int(cfg.ais.batch_size)
    n = per_batch * args.batches + 2
    if not (work / "pool").exists():
        make_pool(work / "pool", max(n, 300))
    if not cfg.catalog_path().exists():
        subprocess.run([sys.executable, "-m", "activelo_dist", "data", "catalog", str(work / "pool"),
                        "--out", str(cfg.catalog_path())], check=True, stdout=subprocess.DEVNULL)
    catalog = read_catalog(cfg.catalog_path())
    if len(catalog) < n:
        raise SystemExit(f"{cfg.catalog_path()}: {len(catalog)} sequences, need {n}; use a new --work")
    ckpt = str(pool_scale._checkpoint(cfg, work))
    rows = catalog.slice(0, n).select(["root", "sequence_id"]).to_pydict()
    cache_dir = work / "scoring_work_cache"
    shutil.rmtree(cache_dir, ignore_errors=True)
    kw = scorer_kwargs(cfg, ckpt, 0, 0)
    kw["cache_root"] = str(cache_dir)
    scorer = SequenceScorer(**kw, stride=cfg.ais.pair_stride, max_pairs=cfg.ais.max_pairs_per_sequence)
    scorer({c: np.asarray(v[:2]) for c, v in rows.items()})  # warm-up: torch, open3d

    def batch(start: int) -> float:
        t0 = time.process_time()
        scorer({c: np.asarray(v[start:start + per_batch]) for c, v in rows.items()})
        return 1e3 * (time.process_time() - t0) / per_batch

    starts = [2 + per_batch * b for b in range(args.batches)]
    cold = [batch(s) for s in starts]
    warm = [batch(s) for s in starts for _ in range(2)]
    entry_kb = sum(f.stat().st_size for f in cache_dir.rglob("*") if f.is_file()) / 1e3 / (n - 2)
    shutil.rmtree(cache_dir, ignore_errors=True)
    out = {
        "package": str(Path(activelo_dist.__file__).resolve().parent),
        "cold_ms_per_seq": round(float(np.median(cold)), 2),
        "cold_ms_per_seq_min": round(float(min(cold)), 2),
        "warm_ms_per_seq": round(float(np.median(warm)), 2),
        "warm_ms_per_seq_min": round(float(min(warm)), 2),
        "cache_kb_per_seq": round(entry_kb, 1),
    }
    harness.report(out)
    return out


if __name__ == "__main__":
    main()
