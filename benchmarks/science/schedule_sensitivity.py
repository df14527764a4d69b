"""Can what is added move the model? The benchmark's question, asked without any selection rule.

From one round-0 model (the ITSS set's, a checkpoint of `activelo train`), add fixed sets of
sequences of very different make-up and train under several schedules, then evaluate on the val
split. Per schedule it reports the spread of the val endpoint (the mean log t_rel over the val
sequences) across the added sets beside its spread across training seeds on one set. A schedule in
which the range over added sets is no larger than the seed's spread cannot let any selection matter;
the benchmark needs one where it is larger.

Schedules (`--schedules`, any of):
- ``finetune``: continue the round-0 model at the dropped lr (train.lr_after), as the benchmark
  does today (its 2 epochs per round of 5 added: `--epochs-added` for the added set at once);
- ``keep_lr``: continue it at the undropped lr (train.lr);
- ``late_drop``: continue it at train.lr for the first half of the added epochs, then at lr_after;
- ``scratch``: train from scratch on the whole set, `--epochs-scratch` epochs, dropping the lr
  after `--epochs-init` (the round-0 model's own shape on the larger set).

Added sets (`--sets`, any of): ``light`` (the lowest snow rate first), ``heavy`` (the highest
first), ``randomK`` (K random draws, seeded by K). Each has `--n-added` pool sequences outside the
initial set. ``seed1`` of a schedule repeats ``random1`` with training seed 1.

    python benchmarks/science/schedule_sensitivity.py --catalog POOL/catalog_noopen.parquet \
        --init ROOT/ray_results/train-<key>/checkpoint_... --initial kitti00,kitti02,kitti05,kitti07,kitti08,kitti09 \
        --root /tmp/sched --config configs/benchmark.yaml

Runs that finished (their val JSON exists) are not run again; `--only` picks a subset, so two
processes can share the work. `--report` only reads what is there.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.append(str(Path(__file__).resolve().parents[1]))  # benchmarks/
import harness  # noqa: E402

SCHEDULES = ("finetune", "keep_lr", "late_drop", "scratch")


def added_sets(catalog: pd.DataFrame, initial: list[str], n: int, names: list[str]) -> dict[str, list[str]]:
    pool = catalog[(catalog.split == "pool") & ~catalog.sequence_id.isin(initial)]
    if len(pool) < n:
        raise SystemExit(f"only {len(pool)} pool sequences outside the initial set; --n-added {n} is too many")
    by_snow = pool.sort_values(["snow_rate", "sequence_id"]).sequence_id.tolist()
    out = {}
    for name in names:
        if name == "light":
            out[name] = by_snow[:n]
        elif name == "heavy":
            out[name] = by_snow[::-1][:n]
        elif name.startswith("random") and name[6:].isdigit():
            rng = np.random.default_rng(int(name[6:]))
            out[name] = sorted(rng.choice(pool.sequence_id.to_numpy(), n, replace=False).tolist())
        else:
            raise SystemExit(f"unknown set {name!r}: light, heavy or randomK")
    return out


def plan(a: argparse.Namespace, sets: dict[str, list[str]]) -> list[dict]:
    jobs = [{"schedule": "base", "set": "none", "seed": 0, "added": []}]  # the round-0 model itself
    for sched in a.schedules:
        for name, seqs in sets.items():
            jobs.append({"schedule": sched, "set": name, "seed": 0, "added": seqs})
        if "random1" in sets:
            jobs.append({"schedule": sched, "set": "random1", "seed": 1, "added": sets["random1"]})
    return jobs


def job_id(j: dict) -> str:
    return f"{j['schedule']}-{j['set']}-s{j['seed']}"


def run_job(a: argparse.Namespace, j: dict, initial: list[str]) -> None:
    out = a.root / f"{job_id(j)}.json"
    if out.exists():
        return
    seqs = ",".join([*initial, *j["added"]])
    common = ["--config", *map(str, a.config), "--set", f"storage.root={a.root / ('store-' + job_id(j))}",
              "--set", f"data.catalog={a.catalog}", "--set", f"train.seed={j['seed']}"]
    cmd = ["activelo", "train", "--sequences", seqs, "--name", f"sched-{job_id(j)}", *common]
    if j["schedule"] == "finetune":
        cmd += ["--init", str(a.init), "--epochs", str(a.epochs_added), "--set", "train.lr_drop_epoch=0"]
    elif j["schedule"] == "keep_lr":
        cmd += ["--init", str(a.init), "--epochs", str(a.epochs_added), "--set", "train.lr_drop_epoch=100000"]
    elif j["schedule"] == "late_drop":  # undropped lr for the first half of the added epochs, then dropped
        drop = a.epochs_init + a.epochs_added // 2
        cmd += ["--init", str(a.init), "--epochs", str(a.epochs_added), "--set", f"train.lr_drop_epoch={drop}"]
    else:
        cmd += ["--epochs", str(a.epochs_scratch), "--set", f"train.lr_drop_epoch={a.epochs_init}"]
    ev = a.root / f"{job_id(j)}.eval.json"
    t0 = time.perf_counter()
    if j["schedule"] == "base" and not ev.exists():
        cmd = ["activelo", "evaluate", "--checkpoint", str(a.init), "--split", "val", "--out", str(ev), "--force",
               *common]
        print("$", " ".join(cmd), flush=True)
        _run(cmd)
    if ev.exists():  # evaluated before the summary was written, or the round-0 model: keep it
        res = json.loads(ev.read_text())
        ckpt, t_train, t_eval = res["params"]["checkpoint"], float("nan"), res["wall_s"]
    else:
        print("$", " ".join(cmd), flush=True)
        ckpt = _run(cmd).stdout.strip().splitlines()[-1]
        t_train = time.perf_counter() - t0
        cmd = ["activelo", "evaluate", "--checkpoint", ckpt, "--split", "val", "--out", str(ev), "--force", *common]
        print("$", " ".join(cmd), flush=True)
        _run(cmd)
        res = json.loads(ev.read_text())
        t_eval = time.perf_counter() - t0 - t_train
    rows = [{"sequence_id": k, "t_rel": v["t_rel"], "r_rel": v["r_rel"]} for k, v in res["sequences"].items()]
    out.write_text(json.dumps({**j, "checkpoint": ckpt, "train_s": t_train, "eval_s": t_eval, "rows": rows}, indent=1))
    print(f"{job_id(j)}: train {t_train:.0f} s, mean log t_rel {endpoint(rows):+.4f}", flush=True)


def _run(cmd: list[str]) -> subprocess.CompletedProcess:
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise SystemExit(f"{cmd[0]} {cmd[1]} failed (exit {res.returncode}):\n{res.stderr[-3000:]}")
    return res


def endpoint(rows: list[dict]) -> float:
    return float(np.mean([np.log(r["t_rel"]) for r in rows]))


def report(root: Path) -> dict:
    res = [json.loads(f.read_text()) for f in sorted(root.glob("*-s[0-9].json"))]
    if not res:
        raise SystemExit(f"no finished runs under {root}")
    t = pd.DataFrame([{"schedule": r["schedule"], "set": r["set"], "seed": r["seed"],
                       "endpoint": endpoint(r["rows"]), "train_s": r["train_s"],
                       **{x["sequence_id"]: x["t_rel"] for x in r["rows"]}} for r in res])
    seqs = [c for c in t.columns if c.startswith("val_")]
    print("val t_rel % per sequence, and the endpoint (mean log t_rel over the val sequences)")
    print(t.sort_values(["schedule", "set", "seed"]).round(3).to_string(index=False))
    figures: dict = {"n_runs": len(t), "n_val_sequences": len(seqs)}
    base = t[t.schedule == "base"]
    if len(base):
        figures["base_log"] = round(float(base.endpoint.iloc[0]), 4)
        print(f"\nthe round-0 model itself (initial set only): {figures['base_log']:+.3f}")
    print(f"\n{'schedule':>10} {'best':>8} {'worst':>8} {'range sets':>11} {'seed |d|':>9} {'range/seed':>10}")
    for sched, g in t[t.schedule != "base"].groupby("schedule"):
        s0 = g[g.seed == 0]
        rng = float(s0.endpoint.max() - s0.endpoint.min())
        pair = g[g.set == "random1"].set_index("seed").endpoint
        seed_d = float(abs(pair.get(1, np.nan) - pair.get(0, np.nan)))
        print(f"{sched:>10} {s0.endpoint.min():>8.3f} {s0.endpoint.max():>8.3f} {rng:>11.3f} {seed_d:>9.3f} "
              f"{rng / seed_d if seed_d > 0 else np.nan:>10.2f}")
        figures[f"{sched}_set_range_log"] = round(rng, 4)
        figures[f"{sched}_seed_absdiff_log"] = None if np.isnan(seed_d) else round(seed_d, 4)
        figures[f"{sched}_best_log"] = round(float(s0.endpoint.min()), 4)
        figures[f"{sched}_train_s_median"] = round(float(g.train_s.median()), 1)
        for name, e in s0.set_index("set").endpoint.items():
            figures[f"{sched}_{name}_log"] = round(float(e), 4)
    return figures


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--catalog", type=Path, required=True)
    p.add_argument("--init", type=Path, help="the round-0 checkpoint (needed unless --report)")
    p.add_argument("--initial", default="", help="comma-separated initial set the checkpoint trained on")
    p.add_argument("--root", type=Path, required=True)
    p.add_argument("--config", type=Path, nargs="+", default=[Path("configs/benchmark.yaml")])
    p.add_argument("--schedules", nargs="+", default=list(SCHEDULES), choices=SCHEDULES)
    p.add_argument("--sets", nargs="+", default=["light", "heavy", "random1", "random2"])
    p.add_argument("--n-added", type=int, default=10)
    p.add_argument("--epochs-added", type=int, default=4, help="epochs on the initial + added set (2 per 5 added today)")
    p.add_argument("--epochs-init", type=int, default=8)
    p.add_argument("--epochs-scratch", type=int, default=12)
    p.add_argument("--only", nargs="*", default=None, help="job ids to run (schedule-set-sSEED)")
    p.add_argument("--report", action="store_true", help="only report the finished runs")
    a = p.parse_args()
    if not a.report:
        if a.init is None or not a.initial:
            raise SystemExit("--init and --initial are needed to run (or pass --report)")
        catalog = pd.read_parquet(a.catalog)
        initial = a.initial.split(",")
        unknown = sorted(set(initial) - set(catalog.sequence_id))
        if unknown:
            raise SystemExit(f"{a.catalog}: initial sequences {unknown} are not in the catalog")
        a.root.mkdir(parents=True, exist_ok=True)
        sets = added_sets(catalog, initial, a.n_added, a.sets)
        (a.root / "sets.json").write_text(json.dumps({"initial": initial, "added": sets}, indent=1))
        jobs = [j for j in plan(a, sets) if a.only is None or job_id(j) in a.only]
        for i, j in enumerate(jobs):
            print(f"[{i + 1}/{len(jobs)}] {job_id(j)}", flush=True)
            run_job(a, j, initial)
    harness.report(report(a.root))


if __name__ == "__main__":
    main()
