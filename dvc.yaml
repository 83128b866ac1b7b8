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
    metrics:
    - outputs/validation.json:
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
        args: -c configs/laco_quick.yaml -c configs/laco_blind.yaml --trainer.val_check_interval ${train.blind_steps}
        steps: ${train.blind_steps}
        loader_workers: 0
      laco_quick:
        args: -c configs/laco_quick.yaml --trainer.val_check_interval ${train.quick_steps}
        steps: ${train.quick_steps}
        loader_workers: ${workers}
    do:
      cmd: >-
        rm -rf outputs/train/${key} &&
        python -m lapp_model fit ${item.args} --trainer.max_steps ${item.steps}
        --data.num_workers ${item.loader_workers} --seed_everything ${seed}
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
    foreach: [laco_rgbd_quick, laco_rgbd_nolang, laco_blind, laco_quick]
    do:
      cmd: python -m lapp_model export --ckpt 
        outputs/train/${item}/checkpoints/best.ckpt --out models/${item} 
        --shards datasets/shards
      deps:
      - lapp_model/export.py
      - outputs/train/${item}/checkpoints
      outs:
      - models/${item}

  evaluate:
    cmd: >-
      python -m lapp_model.evaluate --model models/laco_rgbd_quick --baseline models/laco_rgbd_nolang
      --blind models/laco_blind --rgb-only models/laco_quick --point-checker
      --shards datasets/shards --out outputs/eval
    deps:
    - lapp_model
    - models/laco_rgbd_quick
    - models/laco_rgbd_nolang
    - models/laco_blind
    - models/laco_quick
    - datasets/shards
    outs:
    - outputs/eval/tables.md:
        cache: false
    - outputs/eval/metrics.json:
        cache: false
    metrics:
    - outputs/eval/summary.json:
        cache: false

  plan_eval:
    cmd: >-
      python -m planning.plan_eval --problems ${plan_eval.problems} --seed ${plan_eval.seed}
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

  # The notebooks executed on the outputs above and rendered to HTML (pipelines/notebooks.py);
  # the test suite runs the same notebooks on small data (tests/test_notebooks.py).
  notebooks:
    cmd: >-
      python -m pipelines.notebooks notebooks/01_dataset.ipynb notebooks/02_training.ipynb
      notebooks/03_planning.ipynb --out outputs/notebooks
      --param train_runs=laco_rgbd_quick,laco_rgbd_nolang,laco_blind,laco_quick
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
      - outputs/train/laco_quick/dvclive
      - outputs/eval/metrics.json
      - outputs/eval/tables.md
      - outputs/plan_eval
      - outputs/plan_eval.json
    outs:
      - outputs/notebooks:
          cache: false
