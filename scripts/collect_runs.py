"""Copy a benchmark piece's finished run folders into the repository (docs/results/runs/<piece>/).

    python scripts/collect_runs.py ROOT/runs/benchmark docs/results/runs/<piece> --commit <sha> \
        --note "what ran: command, machine, wall"

Per finished run folder ``<strategy>-s<seed>/`` it copies ``state.json``, ``config.yaml`` and every
``eval_r<round>.json`` (checkpoints, poses, plots and score tables stay out). A run whose state is
not finished is listed and left out. ``piece.json`` records the code commit, the note and the runs.
A ``config.yaml`` holding a tracking URI with credentials is refused.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import sys
from pathlib import Path

RUN = re.compile(r"^.+-s\d+$")
EVAL = re.compile(r"^eval_r\d+\.json$")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", type=Path, help="the experiment folder of a storage root (ROOT/runs/<experiment>)")
    ap.add_argument("dest", type=Path, help="docs/results/runs/<piece>")
    ap.add_argument("--commit", required=True, help="the code commit the piece ran")
    ap.add_argument("--note", default="", help="command, machine, wall time")
    args = ap.parse_args()
    if not args.runs.is_dir():
        print(f"{args.runs}: no such folder of runs", file=sys.stderr)
        return 1
    copied, skipped = [], []
    for run in sorted(p for p in args.runs.iterdir() if p.is_dir() and RUN.match(p.name)):
        state_file = run / "state.json"
        try:
            state = json.loads(state_file.read_text())
        except (OSError, ValueError) as exc:
            skipped.append(f"{run.name} (state.json unreadable: {exc})")
            continue
        if not state.get("finished"):
            skipped.append(f"{run.name} (not finished)")
            continue
        cfg = run / "config.yaml"
        if cfg.is_file() and re.search(r"://[^/\s:@]+:[^/\s@]+@", cfg.read_text()):
            print(f"{cfg}: holds a tracking URI with credentials; not copied", file=sys.stderr)
            return 1
        out = args.dest / run.name
        out.mkdir(parents=True, exist_ok=True)
        files = [state_file] + ([cfg] if cfg.is_file() else []) + sorted(p for p in run.iterdir() if EVAL.match(p.name))
        for f in files:
            shutil.copy2(f, out / f.name)
        copied.append(run.name)
    args.dest.mkdir(parents=True, exist_ok=True)
    (args.dest / "piece.json").write_text(json.dumps(
        {"commit": args.commit, "note": args.note, "runs": copied, "left_out": skipped}, indent=2) + "\n")
    print(f"copied {len(copied)} run folders to {args.dest}: {', '.join(copied) or '-'}")
    for s in skipped:
        print(f"left out: {s}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
