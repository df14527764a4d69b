"""Export a training checkpoint as a small shippable model file (no optimizer state).

    python scripts/export_model.py CHECKPOINT_DIR_OR_PT OUT.pt [--about key=value ...]
"""

from __future__ import annotations

import argparse

from activelo_dist.model.infer import export_checkpoint

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("checkpoint")
ap.add_argument("out")
ap.add_argument("--about", action="append", default=[], help="key=value metadata stored in the file")
args = ap.parse_args()
about = dict(a.split("=", 1) for a in args.about)
print(export_checkpoint(args.checkpoint, args.out, about))
