# The paper's protocol on the `benchmark` synthetic pool (docs/results.md; the deviations from the
# paper are in docs/results.md "Deviations").
# Pool: 69 sequences (11 clear replays of KITTI 00-10 + 58 snowy, 36 scans each); test: 18
# sequences of 300 scans drawn from the pool's world (dynamic 6, snowy_1 light 6, snowy_2 heavy 6)
# and val: 6 (2 per group, other seeds) for tuning (preset version 3; docs/synth.md). Evaluation
# uses every pair of the 18 test sequences (5382 pairs).
# Protocol (paper Section IV): 6 initial sequences by ITSS from itss.domain (general), +5 per round
# for 6 rounds: 6 / 11 / 16 / 21 / 26 / 31 / 36 sequences; evaluated at the paper's budgets
# 9 / 23 / 38 / 52 % (rounds 0 / 2 / 4 / 6: 8.7 / 23.2 / 37.7 / 52.2 %). `random` adds random
# sequences to the same ITSS set (seeded); `random_init` is the ITSS ablation (Table II): its 6
# sequences drawn at random from itss.domain, trained and evaluated at 9 % only. srl and pil are
# Eq. 17 with weights (1, 0) and (0, 1) (the AIS ablation, Table III, at 23/38/52 %; their 9 %
# row is activelo's round-0 model, shared by construction). `oracle` ranks by the current model's
# true pose error: the positive control, not a method (marked in every table).
# Training uses every frame pair of every selected sequence (35 per pool sequence): with 3 pairs
# per sequence what the net trained on hardly mattered (docs/results.md). Schedule sized to fit
# the 2-core machine: 8 epochs first, +2 per round over the whole selected set; lr 1e-3 -> 1e-4
# after the initial epochs (global epoch 8, strategy.lr_drop_after_init), which the full pool's
# 10 epochs reach. 512 points per scan, the default 2-level net with its dense refinement;
# scoring: 3 frame pairs per pool sequence, 3 AIS augmentations (their passes without the dense
# refinement: ais.pil_dense, docs/active_loop.md), 2 scoring actors.
# The run is made in pieces (a few seeds each, one storage root per piece) whose run folders are
# committed under docs/results/runs/ and read by `activelo compare --runs docs/results/runs`.
storage:
  root: runs/benchmark
data:
  synth_preset: benchmark
preprocessing:
  n_points: 512
train:
  max_pairs_per_sequence: 0   # every pair
itss:
  u: 6
ais:
  h: 5
  n_augmentations: 3
  max_pairs_per_sequence: 3
  num_actors: 2
  pil_dense: false
strategy:
  names: [activelo, random, oracle, srl, pil, random_init, full]
  seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8]   # >= 9 for activelo / random / oracle; srl, pil, full on 3
  rounds: 6            # 6 + 6 x 5 = 36 sequences = 52 % of 69
  eval_budgets_pct: [9, 23, 38, 52]
  epochs_init: 8
  epochs_round: 2
  epochs_full: 10
  lr_drop_after_init: true
baselines:
  methods: [icp-po2po, icp-po2pl, kiss-icp, vgicp]
tracking:
  experiment: benchmark
# The analysis, fixed before the run (docs/results.md "Primary endpoint and analysis plan"; the
# values below are also the defaults). Test split (preset benchmark v3): 18 sequences of 300
# scans (6 dynamic, 6 snowy_1, 6 snowy_2) for the reported numbers only; every tuning decision
# uses the val split (6 sequences, 2 per group, other seeds): --set evaluation.split=val.
compare:
  metric: t_rel
  alpha: 0.05
  # ActiveLO − random: per seed, the mean over 23/38/52 % and the test sequences of
  # log(t_rel_activelo / t_rel_random); over seeds a 95 % t interval and an exact sign-flip p.
  primary: {a: activelo, b: random, budgets: [23, 38, 52]}
  secondary:  # Holm-adjusted as one family
    - {a: activelo, b: random, budgets: [23]}
    - {a: activelo, b: random, budgets: [38]}
    - {a: activelo, b: random, budgets: [52]}
    - {a: activelo, b: srl, budgets: [23, 38, 52]}
    - {a: activelo, b: pil, budgets: [23, 38, 52]}
    - {a: oracle, b: random, budgets: [23, 38, 52]}
    - {a: activelo, b: random_init, budgets: [9]}
  # "ActiveLO at 52 % matches full training": TOST, 90 % interval of the ratio inside [1/1.2, 1.2]
  equivalence: {a: activelo, b: full, budgets: [52], budget_b: 100}
  equivalence_margin: 0.20
