# The README's main job: the `quickstart` synthetic pool (9 pool sequences: 3 clear KITTI replays
# + 6 snowy; 3 test sequences, one per group), the whole active loop for ActiveLO, random and the
# full pool, on local Ray with 2 CPUs. Finishes in a few minutes on a 2-core machine.
storage:
  root: runs/quickstart
data:
  synth_preset: quickstart
itss:
  u: 2
ais:
  h: 2
  n_augmentations: 4
strategy:
  names: [activelo, random, full]
  seeds: [0]
  rounds: 2
  epochs_init: 4
  epochs_round: 2
  epochs_full: 6
tracking:
  experiment: quickstart
