# `dvc plots show`: each training stage's DVCLive curves (the stages' own `plots`) and these. The page it
# writes loads Vega from a CDN, so offline it stays blank: the notebooks' HTML pages
# (outputs/notebooks/*.html, the `notebooks` stage) draw the same curves and Table 1 as static images.
# `dvc metrics show`: the headline figures only (outputs/eval/summary.json, the planning successes,
# each training run's DVCLive metrics); the full numbers are in outputs/eval/metrics.json,
# outputs/plan_eval*/metrics.json and the validation reports.
plots:
  - Table 1, accuracy per number of conditioned objects:
      template: linear
      x: n
      x_label: objects the prompt names (n)
      y_label: accuracy on the test split (default prompts)
      y:
        outputs/eval/accuracy_by_n.csv: [laco_accuracy, no_language_baseline_accuracy,
          blind_network_no_image_accuracy, point_cloud_checker_oracle_masks_accuracy]
  - Table 1, balanced accuracy per number of conditioned objects:
      template: linear
      x: n
      x_label: objects the prompt names (n)
      y_label: balanced accuracy on the test split (default prompts)
      y:
        outputs/eval/accuracy_by_n.csv: [laco_balanced_accuracy, no_language_baseline_balanced_accuracy,
          blind_network_no_image_balanced_accuracy, point_cloud_checker_oracle_masks_balanced_accuracy]

stages:
  preview:
    cmd: python -m pipelines.preview --seed ${preview.seed} --scenes 
      ${preview.scenes} --split ${preview.split} --out 
      outputs/preview/preview.png
    deps:
    - pipelines/preview.py
    - pipelines/common.py
    - lapp_sim
    - lapp_data
    params:
    - preview
    outs:
    - outputs/preview

  sim_render:
    foreach:
      train: {scenes: '${sim.train_scenes}'}
      unseen_instance: {scenes: '${sim.unseen_instance_scenes}'}
      unseen_class: {scenes: '${sim.unseen_class_scenes}'}
    do:
      cmd: >-
        python -m pipelines.sim_render --split ${key} --scenes ${item.scenes} --seed
        ${seed}
        --frames-per-scene ${sim.frames_per_scene} --states-per-scene ${sim.states_per_scene} --depth-noise ${sim.depth_noise} --workers ${workers}
        --out datasets/sim_${key}
      deps:
      - pipelines/sim_render.py
      - pipelines/common.py
      - pipelines/executor.py
      - lapp_sim
      - lapp_data
      params:
      - seed
      - workers
      - sim
      outs:
      - datasets/sim_${key}

  build_shards:
    cmd: >-
      python -m pipelines.build_shards --episodes datasets/sim_train datasets/sim_unseen_instance
      datasets/sim_unseen_class --seed ${seed} --workers ${workers} --out datasets/shards
    deps:
    - pipelines/build_shards.py
    - pipelines/common.py
    - pipelines/executor.py
    - lapp_data
    - lapp_sim
    - datasets/sim_train
    - datasets/sim_unseen_instance
    - datasets/sim_unseen_class
    params:
    - seed
    outs:
    - datasets/shards

  validate:
    cmd: python -m pipelines.validate datasets/shards --report 
      outputs/validation.json
    deps:
    - pipelines/validate.py
    - pipelines/common.py
    - lapp_data
    - lapp_sim
    - datasets/shards
    outs:
    - outputs/validation.json:
        cache: false

  # --- sim to real (issue 14): the rig's twin scenes, proxy-real recordings of the same rig taken
  # through the real-data path (bags + label files -> ingest_real -> shards), the twin model and
  # its fine-tuning on the recordings, Table 5 (in evaluate) and planning on the held-out recordings.
  sim_render_twin:
    cmd: >-
      python -m pipelines.sim_render --split twin --rig ${sim2real.rig} --scenes ${sim2real.twin_scenes}
      --seed ${seed} --frames-per-scene ${sim2real.twin_frames_per_scene}
      --states-per-scene ${sim2real.twin_states_per_scene} --depth-noise ${sim.depth_noise}
      --workers ${workers} --out datasets/sim_twin
    deps:
    - pipelines/sim_render.py
    - pipelines/common.py
    - lapp_sim
    - lapp_data
    - ${sim2real.rig}
    params:
    - seed
    - workers
    - sim.depth_noise
    - sim2real
    outs:
    - datasets/sim_twin

  make_proxy_real:
    cmd: >-
      python -m pipelines.make_proxy_real --rig ${sim2real.rig} --scenes ${sim2real.proxy_scenes}
      --val-scenes ${sim2real.proxy_val_scenes} --test-scenes ${sim2real.proxy_test_scenes}
      --frames-per-scene ${sim2real.proxy_frames_per_scene}
      --states-per-scene ${sim2real.proxy_states_per_scene} --format ${sim2real.proxy_format} --seed ${seed}
      --out datasets/proxy_real
    deps:
    - pipelines/make_proxy_real.py
    - pipelines/common.py
    - lapp_sim
    - lapp_data
    - ${sim2real.rig}
    params:
    - seed
    - sim2real
    outs:
    - datasets/proxy_real

  ingest_real:
    cmd: python -m pipelines.ingest_real --input datasets/proxy_real --out datasets/real
    deps:
    - pipelines/ingest_real.py
    - pipelines/common.py
    - lapp_sim
    - lapp_data
    - datasets/proxy_real
    outs:
    - datasets/real

  build_shards_sim2real:
    cmd: >-
      python -m pipelines.build_shards --episodes datasets/sim_twin datasets/real --seed ${seed}
      --workers ${workers} --out datasets/shards_s2r
    deps:
    - pipelines/build_shards.py
    - pipelines/common.py
    - lapp_data
    - lapp_sim
    - datasets/sim_twin
    - datasets/real
    params:
    - seed
    outs:
    - datasets/shards_s2r

  validate_sim2real:
    cmd: python -m pipelines.validate datasets/shards_s2r --report outputs/validation_s2r.json
    deps:
    - pipelines/validate.py
    - pipelines/common.py
    - lapp_data
    - lapp_sim
    - datasets/shards_s2r
    outs:
    - outputs/validation_s2r.json:
        cache: false

  # The baselines validate once, at their last step (the checkpoint export reads), whatever
  # their step budget in params.yaml; the main model validates as its config says.
  train:
    foreach:
      laco_rgbd_quick:
        args: -c configs/laco_rgbd_quick.yaml
        steps: ${train.rgbd_steps}
        loader_workers: 0
      laco_rgbd_nolang:
        args: -c configs/laco_rgbd_quick.yaml -c configs/laco_rgbd_nolang.yaml --trainer.val_check_interval ${train.rgbd_baseline_steps}
        steps: ${train.rgbd_baseline_steps}
        loader_workers: 0
      laco_blind:
        args: -c configs/laco_rgb_quick.yaml -c configs/laco_blind.yaml --trainer.val_check_interval ${train.blind_steps}
        steps: ${train.blind_steps}
        loader_workers: 0
      laco_rgb_quick:
        args: -c configs/laco_rgb_quick.yaml --trainer.val_check_interval ${train.quick_steps}
        steps: ${train.quick_steps}
        loader_workers: ${workers}
    do:
      cmd: >-
        rm -rf outputs/train/${key} &&
        python -m lapp_model fit ${item.args} --trainer.max_steps ${item.steps}
        --data.num_workers ${item.loader_workers} --seed_everything ${seed}
        --trainer.accelerator ${train.accelerator} --trainer.devices ${train.devices}
        --trainer.strategy ${train.strategy}
      deps:
      - lapp_model
      - configs
      - datasets/shards
      params:
      - seed
      - workers
      - train
      outs:
      - outputs/train/${key}/checkpoints
      metrics:
      - outputs/train/${key}/dvclive/metrics.json:
          cache: false
      plots:
      - outputs/train/${key}/dvclive/plots/metrics:
          x: step
          cache: false

  export:
    foreach: [laco_rgbd_quick, laco_rgbd_nolang, laco_blind, laco_rgb_quick]
    do:
      cmd: python -m lapp_model export --ckpt 
        outputs/train/${item}/checkpoints/best.ckpt --out models/${item} 
        --shards datasets/shards
      deps:
      - lapp_model
      - outputs/train/${item}/checkpoints
      outs:
      - models/${item}

  # The twin model starts from the general sim model's export, the fine-tuned one from the twin
  # model's (configs/laco_twin.yaml, configs/laco_finetune.yaml: --model.init_from an export).
  train_sim2real:
    foreach:
      laco_twin:
        args: -c configs/laco_finetune.yaml -c configs/laco_twin.yaml
        init_from: models/laco_rgbd_quick
        steps: ${sim2real.twin_steps}
      laco_finetune:
        args: -c configs/laco_finetune.yaml
        init_from: models/laco_twin
        steps: ${sim2real.finetune_steps}
    do:
      cmd: >-
        rm -rf outputs/train/${key} &&
        python -m lapp_model fit ${item.args} --model.init_from ${item.init_from}
        --data.shards datasets/shards_s2r --trainer.max_steps ${item.steps}
        --trainer.val_check_interval ${item.steps} --seed_everything ${seed}
        --trainer.accelerator ${train.accelerator} --trainer.devices ${train.devices}
        --trainer.strategy ${train.strategy}
      deps:
      - lapp_model
      - configs
      - datasets/shards_s2r
      - ${item.init_from}
      params:
      - seed
      - sim2real
      - train.accelerator
      - train.devices
      - train.strategy
      outs:
      - outputs/train/${key}/checkpoints
      metrics:
      - outputs/train/${key}/dvclive/metrics.json:
          cache: false
      plots:
      - outputs/train/${key}/dvclive/plots/metrics:
          x: step
          cache: false

  export_sim2real:
    foreach: [laco_twin, laco_finetune]
    do:
      cmd: python -m lapp_model export --ckpt outputs/train/${item}/checkpoints/best.ckpt --out models/${item}
        --shards datasets/shards_s2r
      deps:
      - lapp_model
      - outputs/train/${item}/checkpoints
      outs:
      - models/${item}

  evaluate:
    cmd: >-
      python -m lapp_model.evaluation --model models/laco_rgbd_quick --baseline models/laco_rgbd_nolang
      --blind models/laco_blind --rgb-only models/laco_rgb_quick --point-checker
      --shards datasets/shards --out outputs/eval
      --sim2real-shards datasets/shards_s2r --twin-model models/laco_twin --finetuned-model models/laco_finetune
    deps:
    - lapp_model
    - models/laco_rgbd_quick
    - models/laco_rgbd_nolang
    - models/laco_blind
    - models/laco_rgb_quick
    - models/laco_twin
    - models/laco_finetune
    - datasets/shards
    - datasets/shards_s2r
    outs:
    - outputs/eval/tables.md:
        cache: false
    - outputs/eval/metrics.json:
        cache: false
    - outputs/eval/accuracy_by_n.csv:
        cache: false
    metrics:
    - outputs/eval/summary.json:
        cache: false

  # The example that ships with the package (issue 27, planning/example.py): the default RGB-D model and
  # one held-out frame with a prompt and a goal, made only when the model still scores on the frame and
  # its plan passes the ground truth. planning/example_data is package data and a DVC output, never
  # committed; it lies inside `planning`, so the stage lists the modules it runs (a test keeps the list
  # whole) and the stages that depend on `planning` run after it.
  example:
    cmd: >-
      python -m planning.example --model models/laco_rgbd_quick --episodes datasets/sim_unseen_instance
      --out planning/example_data --min-agreement ${example.min_agreement}
      --min-balanced-accuracy ${example.min_balanced_accuracy} --max-candidates ${example.max_candidates}
      --seed ${example.seed}
    deps:
      - planning/__init__.py
      - planning/example.py
      - planning/frame_problems.py
      - planning/scene_plan.py
      - planning/collision.py
      - planning/frame_sources.py
      - planning/ik.py
      - planning/journal.py
      - planning/judge.py
      - planning/ompl_planner.py
      - planning/path.py
      - planning/physics.py
      - planning/problems.py
      - planning/results.py
      - planning/robot.py
      - planning/run_config.py
      - planning/scenes.py
      - planning/support_plane.py
      - planning/trajectory.py
      - planning/trajopt.py
      - planning/types.py
      - planning/unknown_names.py
      - lapp_sim
      - lapp_data
      - lapp_model
      - models/laco_rgbd_quick
      - datasets/sim_unseen_instance
    params:
      - example
    outs:
      - planning/example_data

  plan_eval:
    cmd: >-
      python -m planning.plan_eval --tasks ${plan_eval.tasks} --problems ${plan_eval.problems} --seed ${plan_eval.seed}
      --planners ${plan_eval.planners} --workers ${workers} --model models/laco_rgbd_quick
      --scenes datasets/shards --out outputs/plan_eval --metrics outputs/plan_eval.json
    deps:
      - planning
      - lapp_sim
      - lapp_data
      - lapp_model
      - models/laco_rgbd_quick
      - datasets/shards
    params:
      - workers
      - plan_eval
    outs:
      - outputs/plan_eval
    metrics:
      - outputs/plan_eval.json:
          cache: false

  # LACO TrajOpt (the fine-tuned model) on the held-out proxy-real recordings, each problem posed in
  # and judged by its recording's true scene (make_proxy_real's NAME.truth.json); the ground-truth
  # TrajOpt beside it on the same problems.
  plan_eval_proxy:
    cmd: >-
      python -m planning.plan_eval --tasks ${plan_eval_proxy.tasks} --problems ${plan_eval_proxy.problems}
      --seed ${plan_eval.seed} --planners ${plan_eval_proxy.planners} --workers ${workers}
      --model models/laco_finetune --scenes datasets/shards_s2r --truth datasets/proxy_real
      --out outputs/plan_eval_proxy --metrics outputs/plan_eval_proxy.json
    deps:
      - planning
      - lapp_sim
      - lapp_data
      - lapp_model
      - models/laco_finetune
      - datasets/shards_s2r
      - datasets/proxy_real
    params:
      - workers
      - plan_eval.seed
      - plan_eval_proxy
    outs:
      - outputs/plan_eval_proxy
    metrics:
      - outputs/plan_eval_proxy.json:
          cache: false

  # Held-out proxy-real frames planned as a user plans them (issue 27, planning/plan_frames.py): each
  # recording's frame read from the recording itself (the rig's camera pose), planning.plan with the
  # fine-tuned model to a tool-tip position and to goal joints, judged by the recording's true scene.
  plan_frames:
    cmd: >-
      python -m planning.plan_frames --recordings datasets/proxy_real --rig ${sim2real.rig}
      --model models/laco_finetune --problems ${plan_frames.problems} --max-recordings ${plan_frames.recordings}
      --frame ${plan_frames.frame} --seed ${plan_eval.seed} --out outputs/plan_frames
      --metrics outputs/plan_frames.json
    deps:
      - planning
      - lapp_sim
      - lapp_data
      - lapp_model
      - models/laco_finetune
      - datasets/proxy_real
      - ${sim2real.rig}
    params:
      - plan_eval.seed
      - plan_frames
    outs:
      - outputs/plan_frames
    metrics:
      - outputs/plan_frames.json:
          cache: false

  # The notebooks executed on the outputs above and rendered to HTML (pipelines/notebooks.py);
  # the test suite runs the same notebooks on small data (tests/end_to_end/test_notebooks.py).
  notebooks:
    cmd: >-
      python -m pipelines.notebooks notebooks/01_dataset.ipynb notebooks/02_training.ipynb
      notebooks/03_planning.ipynb --out outputs/notebooks
      --param train_runs=laco_rgbd_quick,laco_rgbd_nolang,laco_blind,laco_rgb_quick,laco_twin,laco_finetune
    deps:
      - pipelines/notebooks.py
      - notebooks
      - lapp_data
      - lapp_sim
      - lapp_model
      - planning
      - datasets/shards
      - datasets/sim_train
      - datasets/sim_unseen_instance
      - datasets/sim_unseen_class
      - outputs/train/laco_rgbd_quick/dvclive
      - outputs/train/laco_rgbd_nolang/dvclive
      - outputs/train/laco_blind/dvclive
      - outputs/train/laco_rgb_quick/dvclive
      - outputs/train/laco_twin/dvclive
      - outputs/train/laco_finetune/dvclive
      - outputs/eval/metrics.json
      - outputs/eval/tables.md
      - outputs/plan_eval
      - outputs/plan_eval.json
    outs:
      - outputs/notebooks:
          cache: false
