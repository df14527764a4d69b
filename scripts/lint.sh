#!/usr/bin/env bash
# The lint gate: ruff over the code and tests, then mypy over the package (configuration in pyproject.toml).
# Prints one line per tool and exits non-zero when either fails (both always run).
set -uo pipefail
cd "$(dirname "$0")/.."

status=0

if out=$(python -m ruff check activelo_dist tests benchmarks jobs scripts 2>&1); then
    echo "ruff: ok ($(printf '%s\n' "$out" | tail -n 1))"
else
    printf '%s\n' "$out" >&2
    echo "ruff: FAILED ($(printf '%s\n' "$out" | grep -E '^Found [0-9]+ error' | tail -n 1))"
    status=1
fi

if out=$(python -m mypy activelo_dist 2>&1); then
    echo "mypy: ok ($(printf '%s\n' "$out" | tail -n 1))"
else
    printf '%s\n' "$out" >&2
    echo "mypy: FAILED ($(printf '%s\n' "$out" | tail -n 1))"
    status=1
fi

exit "$status"
