# The paper-scale preset (the paper's §4.1: 5,000 training scenes, about 40 states each), for a
# machine with a GPU and many cores. Keys are params.yaml's; only the values differ:
#
#   dvc exp run -n paper $(python -m pipelines.exp_preset params_paper.yaml)
#
# The projected data cost (measured per-scene figures) is in docs/SCALE.md ("The data stages on Ray").
workers: 16

sim:
  train_scenes: 5000
  unseen_instance_scenes: 250
  unseen_class_scenes: 250
  frames_per_scene: 1
  states_per_scene: 40

train:
  rgbd_steps: 20000
  rgbd_baseline_steps: 5000
  blind_steps: 2000
  quick_steps: 5000
  accelerator: gpu
  devices: 1

sim2real:
  twin_scenes: 500            # the paper: 500 twin scenes, 20-30 frames each
  twin_frames_per_scene: 25
  twin_states_per_scene: 40
  proxy_frames_per_scene: 25
  twin_steps: 4000
  finetune_steps: 1000

plan_eval:
  problems: 100
