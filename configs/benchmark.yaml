# The paper's protocol on the `benchmark` synthetic pool (69 pool sequences: 11 clear replays of
# KITTI 00-10 + 58 snowy; 19 test sequences: dynamic 2, snowy_1 9, snowy_2 8):
# 6 initial sequences (ITSS), +5 per round, evaluated at 9/23/38/52 % of the pool and the full
# pool at 100 %; strategies activelo, srl, pil, random x 3 seeds, full.
# Schedule as in the paper: 15 epochs first, +5 per round, 50 for the full pool; lr 1e-3 -> 1e-4
# after epoch 15. Model, points and pairs sized so the whole benchmark fits 2 CPUs in <= 120 min.
storage:
  root: runs/benchmark
data:
  synth_preset: benchmark
itss:
  u: 6
ais:
  h: 5
strategy:
  names: [activelo, srl, pil, random, full]
  seeds: [0, 1, 2]
  rounds: 6            # 6 + 6x5 = 36 sequences = 52 % of 69
  eval_every: 2        # rounds 0, 2, 4, 6 = 9, 23, 38, 52 %
  epochs_init: 15
  epochs_round: 5
  epochs_full: 50
tracking:
  experiment: benchmark
