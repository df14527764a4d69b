#!/usr/bin/env bash
# The test suite: every test, the slow end-to-end ones included (deselect locally with -m "not slow").
set -euo pipefail
cd "$(dirname "$0")/.."
export OMP_NUM_THREADS=1
python -m pytest -q --timeout=900 "$@"
