"""Odometry drift and speed on a catalog: KISS-ICP, plain ICP against the local map, the net frame to
frame and the net against the local map, on the same scans (one thread).

    python benchmarks/perf/odometry.py --checkpoint models/synthetic-benchmark.pt --catalog POOL/catalog.parquet \
        [--split test] [--sequences test_s1_0 ...] [--methods kiss-icp icp-map net-f2f net-map] \
        [--max-scans 0] [--jsonl rows.jsonl] [--clock wall|cpu] [--set model.local_map.max_points_per_voxel=10 ...]
    python benchmarks/perf/odometry.py --catalog POOL/catalog.parquet --summarize a.jsonl b.jsonl   # pool split runs

Methods: ``kiss-icp`` (data/baselines.py, the evaluation config's parameters), ``icp-map`` (the project's
point-to-plane solver against the local map, no learned weight, model/local_map.py), ``net-f2f`` (the net,
each scan against the previous one, constant-velocity start: ``activelo evaluate``'s default), ``net-map``
(the net against the local map: ``model.inference=local_map``), and any other classical baseline name
(``icp-po2pl``, ``vgicp``, ``icp-po2po``) for the "best classical method" of each sequence.

``net-map-before`` / ``icp-map-before``: the same with the first version's map path (``search: rebuild``,
``normals: all``; model/local_map.py ``FIRST_VERSION``), for a before/after speed comparison in one run.

Each sequence's scans are preprocessed once per scan source (in memory, timed): the net frame to frame
from the preprocessing (``ScanCache``), the map methods from ``MapScans`` (normals only for the points the
map keeps; ``*-before``: ``ScanCache``); KISS-ICP and the other baselines read the raw scans (their own
preprocessing is inside their time). Every time is taken on two clocks at once, this process's CPU time
and wall; ``--clock`` picks the one of the frames/s figure. Drift as ``activelo evaluate`` computes it
(camera-0 frame, KITTI segments); group rows pool the segments of their sequences. Prints one line per
sequence and method, then a JSON object on the last line: per method the group t_rel (%) / r_rel
(deg/100m), ``cpu_s_per_frame`` and ``wall_s_per_frame`` all in (preprocessing included), the parts in
ms per frame on both clocks (``preprocess``, ``map``, ``register``, ``update``; ``tree`` for net-f2f,
``all`` for a baseline), the 1-minute load average at the end; per sequence the t_rel of each method;
wins of net-map against KISS-ICP; divergences (a sequence over 2x its best classical method).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.append(str(Path(__file__).resolve().parents[1]))  # benchmarks/: the shared harness
import harness  # noqa: E402

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

CLASSICAL_MAP = "icp-map"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", default=str(Path(__file__).resolve().parents[2] / "models" / "synthetic-benchmark.pt"))
    ap.add_argument("--catalog", required=True)
    ap.add_argument("--split", default="test")
    ap.add_argument("--sequences", nargs="*", default=None)
    ap.add_argument("--methods", nargs="*", default=["kiss-icp", "icp-map", "net-f2f", "net-map"])
    ap.add_argument("--max-scans", type=int, default=0, help="first N scans of each sequence (0 = all)")
    ap.add_argument("--jsonl", default=None, help="append each (sequence, method) row here as it finishes")
    ap.add_argument("--clock", choices=["wall", "cpu"], default="wall",
                    help="seconds of every figure: wall clock, or this process's CPU time (a loaded machine)")
    ap.add_argument("--summarize", nargs="*", default=None, metavar="JSONL",
                    help="no run: pool the rows of earlier --jsonl files (runs split over sequences) into the JSON")
    ap.add_argument("--set", dest="sets", action="append", default=[], help="config override (model.local_map.*)")
    args = ap.parse_args()
    if args.summarize:
        harness.report(summarize_rows(args.summarize, args.catalog))
        return

    import torch

    from activelo_dist.config import load_config
    from activelo_dist.core.metrics import KITTI_LENGTHS_M, SequenceErrors, average_rows, summarize
    from activelo_dist.data.baselines import BASELINES, baseline_params, get_baseline
    from activelo_dist.data.catalog import read_catalog
    from activelo_dist.data.kitti import KittiSequence
    from activelo_dist.data.preprocess import PreprocessParams, ScanCache
    from activelo_dist.model.infer import load_checkpoint, predict_scans
    from activelo_dist.model.local_map import (
        FIRST_VERSION,
        run_local_map,
        scan_source,
        source_params,
    )
    from activelo_dist.model.pairs import with_tree
    from activelo_dist.pipeline.evaluate import evaluate_poses

    torch.set_num_threads(1)

    def clock():  # both clocks at once: this process's CPU seconds and wall seconds
        return np.array([time.process_time(), time.perf_counter()])

    ci = 0 if args.clock == "cpu" else 1  # the clock of the per-sequence lines and frames/s
    cfg = load_config([], args.sets)
    lm = cfg.model.local_map
    lm_before = lm.model_copy(update=FIRST_VERSION)
    model, meta = load_checkpoint(args.checkpoint)
    pp = source_params(meta, lm)
    pp_f2f = PreprocessParams.from_dict(meta.get("preprocess", {}))
    rows = read_catalog(args.catalog).to_pylist()
    rows = [r for r in rows if (args.split in ("", "all") or r["split"] == args.split)]
    if args.sequences:
        rows = [r for r in rows if r["sequence_id"] in set(args.sequences)]
    if not rows:
        sys.exit(f"{args.catalog}: no sequences in split {args.split!r} {args.sequences or ''}")
    errs: dict[str, dict[str, SequenceErrors]] = {m: {} for m in args.methods}
    secs: dict[str, dict[str, float]] = {m: {} for m in args.methods}
    parts_tot: dict[str, dict[str, np.ndarray]] = {m: {} for m in args.methods}
    n_scans_total = 0
    group_of = {}
    for r in rows:
        sid, root = str(r["sequence_id"]), str(r["root"])
        group_of[sid] = r.get("group") or "all"
        seq = KittiSequence(root, sid)
        frames = [int(f) for f in seq.scan_frames][: args.max_scans or None]
        sub = _Subset(seq, frames)
        prepared: dict = {}  # per scan source: (scans, [cpu, wall] seconds of preprocessing)
        sources = {"f2f": lambda: ScanCache(None, pp_f2f), "before": lambda: scan_source(pp, lm_before),
                   "map": lambda: scan_source(pp, lm)}

        def scans_of(kind, prepared=prepared, sources=sources, root=root, sid=sid, frames=frames):
            if kind not in prepared:
                src = sources[kind]()
                t0 = clock()
                scans = [src.get(root, sid, f) for f in frames]
                prepared[kind] = (scans, clock() - t0)
            return prepared[kind]

        n_scans_total += len(frames)
        for m in args.methods:
            parts: dict = {}
            if m in BASELINES:
                t0 = clock()
                odo = get_baseline(m, baseline_params(m, cfg.baselines))
                T = odo.run(seq.iter_scans(frames))
                parts["all"] = clock() - t0
            elif m == "net-f2f":
                scans, prep = scans_of("f2f")
                T, parts = _frame_to_frame(model, scans, predict_scans, with_tree, clock)
                parts = {"preprocess": prep, **parts}
            elif m in ("net-map", "icp-map", "net-map-before", "icp-map-before"):
                before = m.endswith("-before")
                scans, prep = scans_of("before" if before else "map")
                T, odo = run_local_map(model if m.startswith("net") else None, scans, lm_before if before else lm,
                                       pp.max_range_m, "net" if m.startswith("net") else "icp", clock=clock)
                parts = {"preprocess": prep, **odo.timings}
            else:
                sys.exit(f"unknown method {m!r}")
            dt = sum(parts.values())  # [cpu, wall] all in
            for k, v in parts.items():
                parts_tot[m][k] = parts_tot[m].get(k, 0.0) + v
            e = evaluate_poses(sub, T, KITTI_LENGTHS_M, 10)
            errs[m][sid], secs[m][sid] = e, dt
            s = e.summary()
            n = len(frames)
            row = {"sequence_id": sid, "group": group_of[sid], "method": m, "n_scans": n,
                   "t_rel": s["t_rel"], "r_rel": s["r_rel"], "rpe_t": s["rpe_t"], "seconds": float(dt[ci]),
                   "cpu_s_per_frame": float(dt[0]) / n, "wall_s_per_frame": float(dt[1]) / n,
                   "ms_per_scan": {k: 1000 * float(v[0]) / n for k, v in parts.items()},
                   "wall_ms_per_scan": {k: 1000 * float(v[1]) / n for k, v in parts.items()}}
            print(f"{sid:10s} {m:14s} t_rel {_f(s['t_rel'])} r_rel {_f(s['r_rel'])} rpe {_f(s['rpe_t'], 3)} m  "
                  f"{1000 * dt[0] / n:6.1f} cpu-ms/frame {1000 * dt[1] / n:6.1f} wall-ms/frame (all in)  "
                  + " ".join(f"{k} {1000 * v[0] / n:.1f}" for k, v in parts.items()), flush=True)
            if args.jsonl:
                with open(args.jsonl, "a") as fh:
                    fh.write(json.dumps(row) + "\n")
    groups = sorted(set(group_of.values()))
    out: dict = {"clock": args.clock, "catalog": args.catalog, "split": args.split, "n_sequences": len(rows),
                 "n_scans": n_scans_total, "checkpoint": args.checkpoint, "local_map": lm.model_dump(),
                 "source_points": pp.n_points, "load_average_1min": os.getloadavg()[0],
                 "methods": {}, "sequences_t_rel_pct": {}}
    for m in args.methods:
        grow = {g: summarize([errs[m][s] for s in errs[m] if group_of[s] == g]) for g in groups}
        tot = sum(secs[m].values())
        out["methods"][m] = {
            "groups": {g: {"t_rel_pct": v["t_rel"], "r_rel_deg_per_100m": v["r_rel"], "rpe_t_m": v["rpe_t"]}
                       for g, v in grow.items()},
            "avg_t_rel_pct": average_rows(list(grow.values()))["t_rel"],
            "cpu_s_per_frame": float(tot[0]) / max(1, n_scans_total),
            "wall_s_per_frame": float(tot[1]) / max(1, n_scans_total),
            "frames_per_s": n_scans_total / max(float(tot[ci]), 1e-9),
            "cpu_ms_per_frame_parts": {k: 1000 * float(v[0]) / max(1, n_scans_total) for k, v in parts_tot[m].items()},
            "wall_ms_per_frame_parts": {k: 1000 * float(v[1]) / max(1, n_scans_total) for k, v in parts_tot[m].items()},
        }
    for s in group_of:
        out["sequences_t_rel_pct"][s] = {m: errs[m][s].summary()["t_rel"] for m in args.methods}
    classical = [m for m in args.methods if m in BASELINES or m.startswith(CLASSICAL_MAP)]
    if "net-map" in args.methods and "kiss-icp" in args.methods:
        st = out["sequences_t_rel_pct"]
        out["net_map_wins_vs_kiss"] = sorted(s for s in st if _lt(st[s]["net-map"], st[s]["kiss-icp"]))
        out["net_map_losses_vs_kiss"] = sorted(s for s in st if not _lt(st[s]["net-map"], st[s]["kiss-icp"]))
    if "net-map" in args.methods and classical:
        st = out["sequences_t_rel_pct"]
        div = {}
        for s in st:
            best = min((st[s][c] for c in classical if st[s][c] is not None), default=None)
            if best is not None and st[s]["net-map"] is not None and st[s]["net-map"] > 2 * best:
                div[s] = {"net_map": st[s]["net-map"], "best_classical": best}
        out["net_map_divergences"] = div
        out["classical_methods_compared"] = classical
    harness.report(out)


def summarize_rows(paths: list[str], catalog: str) -> dict:
    """Group rows from per-sequence JSONL rows: a group's t_rel / r_rel pools its sequences' segments
    (as ``activelo evaluate``), i.e. the per-sequence figures weighted by their segment counts (which
    depend on the ground truth only)."""
    from activelo_dist.core.metrics import KITTI_LENGTHS_M
    from activelo_dist.data.catalog import read_catalog
    from activelo_dist.data.kitti import KittiSequence
    from activelo_dist.pipeline.evaluate import evaluate_poses

    roots = {str(r["sequence_id"]): str(r["root"]) for r in read_catalog(catalog).to_pylist()}
    rows = [json.loads(ln) for p in paths for ln in Path(p).read_text().splitlines() if ln.strip()]
    last = {(r["sequence_id"], r["method"]): r for r in rows}  # a rerun of a (sequence, method) wins
    n_seg: dict[str, int] = {}
    for sid in sorted({k[0] for k in last}):
        seq = _Subset(KittiSequence(roots[sid], sid), [])
        n = next(r["n_scans"] for k, r in last.items() if k[0] == sid)
        seq.scan_frames = np.asarray(seq._seq.scan_frames[:n])
        n_seg[sid] = int(evaluate_poses(seq, seq.poses[seq.scan_frames], KITTI_LENGTHS_M, 10).summary()["n_segments"])
    methods = sorted({k[1] for k in last})
    seqs = sorted(n_seg)
    group_of = {s: next(r["group"] for k, r in last.items() if k[0] == s) for s in seqs}
    out: dict = {"from": paths, "n_sequences": len(seqs), "methods": {}, "sequences_t_rel_pct": {}}
    for m in methods:
        groups = {}
        for g in sorted(set(group_of.values())):
            rs = [(last[(s, m)], n_seg[s]) for s in seqs if group_of[s] == g and (s, m) in last]
            w = sum(n for r, n in rs if r["t_rel"] is not None)
            groups[g] = {"t_rel_pct": sum(r["t_rel"] * n for r, n in rs if r["t_rel"] is not None) / w if w else None,
                         "r_rel_deg_per_100m": sum(r["r_rel"] * n for r, n in rs if r["r_rel"] is not None) / w if w else None,
                         "n_sequences": len(rs)}
        vals = [v["t_rel_pct"] for v in groups.values() if v["t_rel_pct"] is not None]
        ms = [r for k, r in last.items() if k[1] == m]
        out["methods"][m] = {"groups": groups, "avg_t_rel_pct": float(np.mean(vals)) if vals else None,
                             "frames_per_s": sum(r["n_scans"] for r in ms) / max(1e-9, sum(r["seconds"] for r in ms))}
        if all("cpu_s_per_frame" in r for r in ms):
            n_all = sum(r["n_scans"] for r in ms)
            for key in ("cpu_s_per_frame", "wall_s_per_frame"):
                out["methods"][m][key] = sum(r[key] * r["n_scans"] for r in ms) / max(1, n_all)
    st = {s: {m: last[(s, m)]["t_rel"] for m in methods if (s, m) in last} for s in seqs}
    out["sequences_t_rel_pct"] = st
    if "net-map" in methods and "kiss-icp" in methods:
        out["net_map_wins_vs_kiss"] = sorted(s for s in st if _lt(st[s].get("net-map"), st[s].get("kiss-icp")))
        out["net_map_losses_vs_kiss"] = sorted(s for s in st if not _lt(st[s].get("net-map"), st[s].get("kiss-icp")))
        classical = [m for m in methods if not m.startswith("net-")]
        div = {}
        for s in st:
            best = min((st[s][c] for c in classical if st[s].get(c) is not None), default=None)
            if best is not None and st[s].get("net-map") is not None and st[s]["net-map"] > 2 * best:
                div[s] = {"net_map": st[s]["net-map"], "best_classical": best}
        out["net_map_divergences"] = div
        out["classical_methods_compared"] = classical
    return out


class _Subset:
    """A ``KittiSequence`` seen through its first frames only (for ``evaluate_poses``)."""

    def __init__(self, seq, frames):
        self._seq, self.scan_frames = seq, np.asarray(frames, dtype=np.int64)

    def __getattr__(self, name):
        return getattr(self._seq, name)


def _frame_to_frame(model, scans, predict_scans, with_tree, clock=time.perf_counter):
    """The net frame to frame from a constant-velocity start (``infer.predict_sequence``'s loop)."""
    t_tree = t_reg = 0.0 * clock()
    poses = [np.eye(4)]
    prev = None
    T_last = None
    for scan in scans:
        t0 = clock()
        scan = with_tree(scan)
        t1 = clock()
        if prev is not None:
            T = predict_scans(model, [scan], [prev], None if T_last is None else T_last[None])[0]
            T_last = T
            poses.append(poses[-1] @ T)
        t_reg += clock() - t1
        t_tree += t1 - t0
        prev = scan
    return np.stack(poses), {"tree": t_tree, "register": t_reg}


def _f(v, nd=2):
    return "  n/a" if v is None else f"{v:6.{nd}f}"


def _lt(a, b):
    return a is not None and b is not None and a < b


if __name__ == "__main__":
    main()
