#!/usr/bin/env bash
# The test suite. Default: the fast tier (everything not marked slow, a few minutes).
#   bash scripts/test.sh            fast tier
#   bash scripts/test.sh --all      both tiers: fast, then the slow end-to-end tests (what CI runs)
#   bash scripts/test.sh --slow     the slow tier only
# Further arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
export OMP_NUM_THREADS=1
tier=fast
case "${1:-}" in
  --all) tier=all; shift ;;
  --slow) tier=slow; shift ;;
esac
run() { python -m pytest -q --timeout=900 --durations=15 "$@"; }  # the 15 slowest tests, for keeping the suite short
case "$tier" in
  fast) run -m "not slow" "$@" ;;
  slow) run -m slow "$@" ;;
  all)
    start=$(date +%s)
    run -m "not slow" "$@"
    mid=$(date +%s)
    run -m slow "$@"
    end=$(date +%s)
    echo "fast tier $((mid - start)) s, slow tier $((end - mid)) s, whole suite $((end - start)) s"
    ;;
esac
