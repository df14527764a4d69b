# Overlay for `activelo compare` on piece 9 (docs/results.md "Piece 9"): the pool without its 8 open
# sequences (61), so the rounds 0/2/4/6 that the plan evaluates are 9.8 / 26.2 / 42.6 / 59.0 % of it.
strategy:
  eval_budgets_pct: [10, 26, 43, 59]
compare:
  primary: {a: activelo, b: random, budgets: [26, 43, 59]}
  secondary:
    - {a: oracle, b: random, budgets: [26, 43, 59]}
    - {a: oracle, b: random, budgets: [26]}
    - {a: oracle, b: random, budgets: [43]}
    - {a: oracle, b: random, budgets: [59]}
  equivalence: {a: activelo, b: full, budgets: [59], budget_b: 100}
