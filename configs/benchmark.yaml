# The paper's protocol on the `benchmark` synthetic pool, every strategy over 3 seeds, the four
# classical baselines, in one `activelo run --config configs/benchmark.yaml` (docs/results.md).
# Pool: 69 sequences (11 clear replays of KITTI 00-10 + 58 snowy); test: 18 sequences of 300 scans
# drawn from the pool's world (dynamic 6, snowy_1 light 6, snowy_2 heavy 6) and val: 6 (2 per
# group, other seeds) for tuning (preset version 3; docs/synth.md).
# Budgets: 6 initial sequences (ITSS; random draws its own), +10 per round for 3 rounds:
# 6 / 16 / 26 / 36 sequences = 9 / 23 / 38 / 52 % of the pool, evaluated at 9 and 52 %.
# Schedule: 10 epochs first, +5 per round (25 global epochs at 52 %), the full pool 15 epochs
# (3105 pair-steps, more than any 52 % run's ~1300); lr 1e-3 -> 1e-4 after global epoch 15.
# Sized for one 2-CPU machine, the whole run in <= 120 min (docs/results.md has the measured
# wall time and where it goes): 512 points per scan, the default 2-level net with its dense
# refinement (~18 training pairs/s on one core), 3 frame pairs per pool sequence for training
# and for scoring (evenly spread over each 35-pair sequence), 3 AIS augmentations, 2 scoring
# actors; evaluation uses every pair of the 18 test sequences (5382 pairs). Fewer rounds of
# more sequences (h = 10, not 5) halve the fixed per-round costs (Ray Train start ~20 s,
# scoring job start) at the same budgets; evaluating at 2 of the 4 budgets halves the
# evaluation time. activelo/srl/pil share their round-0 model, evaluation and scores per seed.
storage:
  root: runs/benchmark
data:
  synth_preset: benchmark
preprocessing:
  n_points: 512
train:
  max_pairs_per_sequence: 3
itss:
  u: 6
ais:
  h: 10
  n_augmentations: 3
  max_pairs_per_sequence: 3
  num_actors: 2
strategy:
  names: [activelo, srl, pil, random, full]
  seeds: [0, 1, 2]
  rounds: 3            # 6 + 3 x 10 = 36 sequences = 52 % of 69
  eval_every: 3        # rounds 0 and 3 = 9 and 52 %
  epochs_init: 10
  epochs_round: 5
  epochs_full: 15
evaluation:
  baselines: [icp-po2po, icp-po2pl, kiss-icp, vgicp]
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
