# Overlay for `activelo compare` on the oracle pieces (docs/results.md "Piece 7"): the plan of
# configs/benchmark.yaml plus the two other positive controls against random (one Holm family).
compare:
  secondary:
    - {a: activelo, b: random, budgets: [23]}
    - {a: activelo, b: random, budgets: [38]}
    - {a: activelo, b: random, budgets: [52]}
    - {a: activelo, b: srl, budgets: [23, 38, 52]}
    - {a: activelo, b: pil, budgets: [23, 38, 52]}
    - {a: oracle, b: random, budgets: [23, 38, 52]}
    - {a: activelo, b: random_init, budgets: [9]}
    - {a: oracle_reducible, b: random, budgets: [23, 38, 52]}
    - {a: oracle_rotation, b: random, budgets: [23, 38, 52]}
