# Default (small, CPU) profile of the pipeline: `dvc repro` builds it in minutes on a
# 2-core machine. Scale up by editing these numbers (the paper: 5,000 train scenes).
seed: 0
workers: 2

sim:
  train_scenes: 800          # hashed into train / val / test by scene id (80/10/10)
  unseen_instance_scenes: 40 # train classes, held-out instances -> test_unseen_instance
  unseen_class_scenes: 40    # held-out classes -> test_unseen_class
  frames_per_scene: 1
  depth_noise: d435          # stored depth: d435 (a RealSense D435's errors) or none (exact)
  states_per_scene: 160      # the paper: ~40. A state costs a few ground-truth queries, a
                             # scene a render; with this few scenes LACO is short of examples
                             # of where the arm meets objects, so each scene gives 4x as many

preview:
  seed: 0
  scenes: 6
  split: train

train:
  rgbd_steps: 1200          # configs/laco_rgbd_quick.yaml, the CPU profile's default LACO (RGB-D)
  rgbd_baseline_steps: 500  # its unconditioned (no-language) baseline, Table 1
  blind_steps: 400          # configs/laco_blind.yaml, the blind network (no scene), Table 1
  quick_steps: 500          # configs/laco_quick.yaml, the RGB-only LACO (Table 4's row)
  # A baseline trained too briefly flatters LACO, so the no-language baseline keeps 500 steps;
  # the RGB-only LACO scores on the val split what the blind network scores, at 500 steps as at
  # 1000 (within 0.6 points at every n).

plan_eval:
  seed: 0
  problems: 30            # per task and planner; success judged by the ground truth
  planners: trajopt,rrtconnect
