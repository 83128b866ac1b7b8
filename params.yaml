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

sim2real:                    # issue 14: one real rig, its twin scenes and proxy-real recordings
  rig: configs/rigs/xarm7_d435_table.yaml
  twin_scenes: 120           # the paper: 500 twin scenes
  twin_frames_per_scene: 3   # camera perturbed per frame within the calibration error
  twin_states_per_scene: 80
  proxy_scenes: 30           # recordings: 18 train + 2 val for fine-tuning (the paper: 20), 10 held out
  proxy_val_scenes: 2
  proxy_test_scenes: 10
  proxy_frames_per_scene: 8  # the paper: 20-30 images per real scene
  proxy_states_per_scene: 80
  proxy_format: db3          # make_proxy_real --format: db3, what librealsense (a D435, the Viewer) records; bag: legacy
  twin_steps: 200            # the twin model: from the general sim model's export, twin splits only
                             # (its twin val accuracy: 94.7 % after 400 steps, 94.4 % after 100)
  finetune_steps: 200        # then fine-tuned on the recordings, half of every batch twin scenes

preview:
  seed: 0
  scenes: 6
  split: train

train:
  rgbd_steps: 1200          # configs/laco_rgbd_quick.yaml, the CPU profile's default LACO (RGB-D)
  rgbd_baseline_steps: 500  # its no-language baseline, Table 1
  blind_steps: 400          # configs/laco_blind.yaml, the blind network (no scene), Table 1
  quick_steps: 300          # configs/laco_rgb_quick.yaml, the RGB-only LACO (Table 4's row)
  accelerator: cpu          # every training stage's --trainer.accelerator (cpu, gpu, auto)
  devices: 1                # processes or GPUs per training stage; more than 1 with strategy ddp
  strategy: auto            # auto, or ddp (gloo on CPU, NCCL on GPU): the batch size is per process
  # A baseline trained too briefly flatters LACO, so the no-language baseline keeps 500 steps;
  # the RGB-only LACO scores on the val split what the blind network scores, at 500 steps as at
  # 1000 (within 0.6 points at every n), so it trains 300 (78.8 % val accuracy at 500, the blind
  # network 79.2 % at 400).

plan_eval:
  seed: 0
  problems: 30            # per task and planner; success judged by the ground truth
  planners: trajopt,rrtconnect
  # pushes drawn apart for seen and held-out classes (issue 28), each 30 problems: push_1lang draws
  # its target from either, so its figure mixed the two
  tasks: reach_nolang,reach_1lang,push_seen_class,push_held_out_class,reach_1lang_wrong

plan_eval_proxy:           # LACO TrajOpt with the fine-tuned model on the held-out proxy-real recordings
  problems: 30
  tasks: reach_nolang,reach_1lang
  planners: trajopt

plan_frames:               # planning.plan on held-out proxy-real frames, the fine-tuned model (issue 27)
  problems: 3              # reach problems per recording, each to a tool-tip position and to goal joints
  recordings: 10           # the held-out recordings (split: test), by name
  frame: 0

example:                   # the example that ships with the package, planning/example_data (issue 27)
  min_agreement: 0.85      # share of the frame's labelled states the model decides right (at 0.5)
  min_balanced_accuracy: 0.75
  max_candidates: 10       # held-out-instance episodes tried, by name
  seed: 0
