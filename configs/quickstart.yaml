# The README's main job: a small synthetic pool, the whole active loop, local Ray on 2 CPUs.
storage:
  root: runs/quickstart
data:
  synth_preset: quickstart
tracking:
  experiment: quickstart
