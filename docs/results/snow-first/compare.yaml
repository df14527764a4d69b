# Overlay for `activelo compare` on piece 14 (docs/results.md "Piece 14"): the snow-first control
# (catalog snow rate, heaviest first) on the pool without its 8 open sequences (61), beside random
# and the error-ranked oracle of the same seeds (pieces 9 and 10, docs/results/no-open/), so the
# rounds 0/2/4/6 are 9.8 / 26.2 / 42.6 / 59.0 % of it.
strategy:
  eval_budgets_pct: [10, 26, 43, 59]
compare:
  primary: {a: activelo, b: random, budgets: [26, 43, 59]}
  secondary:
    - {a: snow_first, b: random, budgets: [26, 43, 59]}
    - {a: snow_first, b: random, budgets: [26]}
    - {a: snow_first, b: random, budgets: [43]}
    - {a: snow_first, b: random, budgets: [59]}
  equivalence: {a: activelo, b: full, budgets: [59], budget_b: 100}
