# Overlay for `activelo compare` on piece 15 (docs/results.md "Piece 15"): ActiveLO on the pool
# without its 8 open sequences (61), beside random, the error-ranked oracle (pieces 9 and 10,
# docs/results/no-open/) and the snow-first control (piece 14, docs/results/snow-first/) of the
# same seeds; rounds 0/2/4/6 are 9.8 / 26.2 / 42.6 / 59.0 % of the pool. The primary endpoint is the
# benchmark's (configs/benchmark.yaml), at these budgets.
strategy:
  eval_budgets_pct: [10, 26, 43, 59]
compare:
  primary: {a: activelo, b: random, budgets: [26, 43, 59]}
  secondary:
    - {a: activelo, b: random, budgets: [26]}
    - {a: activelo, b: random, budgets: [43]}
    - {a: activelo, b: random, budgets: [59]}
    - {a: activelo, b: snow_first, budgets: [26, 43, 59]}
  equivalence: {a: activelo, b: full, budgets: [59], budget_b: 100}
