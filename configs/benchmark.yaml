# The paper's protocol on the `benchmark` synthetic pool (69 pool sequences: 11 clear replays of
# KITTI 00-10 + 58 snowy; 19 test sequences: dynamic 2, snowy_1 9, snowy_2 8):
# 6 initial sequences (ITSS), +5 per round, evaluated at 9/23/38/52 % of the pool and the full
# pool at 100 %; strategies activelo, srl, pil, random x 3 seeds, full.
# The paper's schedule: 15 epochs first, +5 per round, 50 for the full pool; lr 1e-3 -> 1e-4
# after global epoch 15.
# Sized for a 2-CPU machine (the whole benchmark in well under 120 min): 512 points per scan,
# the default 2-level net, and 8 frame pairs per sequence for training and for scoring (evenly
# spread over each 36-scan sequence). Evaluation uses every pair of the 140-scan test sequences.
storage:
  root: runs/benchmark
data:
  synth_preset: benchmark
preprocessing:
  n_points: 512
train:
  max_pairs_per_sequence: 8
itss:
  u: 6
ais:
  h: 5
  n_augmentations: 4
  max_pairs_per_sequence: 8
strategy:
  names: [activelo, srl, pil, random, full]
  seeds: [0, 1, 2]
  rounds: 6            # 6 + 6 x 5 = 36 sequences = 52 % of 69
  eval_every: 2        # rounds 0, 2, 4, 6 = 9, 23, 38, 52 %
  epochs_init: 15
  epochs_round: 5
  epochs_full: 50
tracking:
  experiment: benchmark
