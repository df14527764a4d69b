# The paper's protocol on the `benchmark` synthetic pool, every strategy over 3 seeds, the four
# classical baselines, in one `activelo run --config configs/benchmark.yaml` (docs/results.md).
# Pool: 69 sequences (11 clear replays of KITTI 00-10 + 58 snowy); test: 19 sequences drawn from
# the pool's world (dynamic 2, snowy_1 light 9, snowy_2 heavy 8; docs/synth.md).
# Budgets: 6 initial sequences (ITSS; random draws its own), +10 per round for 3 rounds:
# 6 / 16 / 26 / 36 sequences = 9 / 23 / 38 / 52 % of the pool, evaluated at 9, 38 and 52 %.
# Schedule: 15 epochs first, +10 per round (45 global epochs at 52 %, as the paper's 15 + 5 x 6
# rounds), the full pool 30 epochs; lr 1e-3 -> 1e-4 after global epoch 15.
# Sized for one 2-CPU machine, the whole run in <= 120 min (docs/results.md has the measured
# wall time): 512 points per scan, the default 2-level net with its dense refinement, 4 frame
# pairs per pool sequence for training and for scoring (evenly spread over each 35-pair
# sequence), 4 AIS augmentations; evaluation uses every pair of the test sequences. Fewer
# rounds of more sequences (h = 10, not 5) halve the fixed per-round costs (Ray Train start,
# scoring job start) at the same budgets; evaluation at 3 of the 4 budgets saves a quarter of
# the evaluation time. activelo/srl/pil share their round-0 model, evaluation and scores per seed.
storage:
  root: runs/benchmark
data:
  synth_preset: benchmark
preprocessing:
  n_points: 512
train:
  max_pairs_per_sequence: 4
itss:
  u: 6
ais:
  h: 10
  n_augmentations: 4
  max_pairs_per_sequence: 4
strategy:
  names: [activelo, srl, pil, random, full]
  seeds: [0, 1, 2]
  rounds: 3            # 6 + 3 x 10 = 36 sequences = 52 % of 69
  eval_every: 2        # rounds 0, 2 and the last (3) = 9, 38, 52 %
  epochs_init: 15
  epochs_round: 10
  epochs_full: 30
evaluation:
  baselines: [icp-po2po, icp-po2pl, kiss-icp, vgicp]
tracking:
  experiment: benchmark
