stages:
  preview:
    cmd: python -m pipelines.preview --seed ${preview.seed} --scenes ${preview.scenes} --split ${preview.split} --out outputs/preview/preview.png
    deps:
      - pipelines/preview.py
      - lapp_sim
      - lapp_data
    params:
      - preview
    outs:
      - outputs/preview

  sim_render:
    foreach:
      train: {scenes: "${sim.train_scenes}"}
      unseen_instance: {scenes: "${sim.unseen_instance_scenes}"}
      unseen_class: {scenes: "${sim.unseen_class_scenes}"}
    do:
      cmd: >-
        python -m pipelines.sim_render --split ${key} --scenes ${item.scenes} --seed ${seed}
        --frames-per-scene ${sim.frames_per_scene} --workers ${workers} --out datasets/sim_${key}
      deps:
        - pipelines/sim_render.py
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
      - lapp_data
      - datasets/sim_train
      - datasets/sim_unseen_instance
      - datasets/sim_unseen_class
    params:
      - seed
    outs:
      - datasets/shards

  validate:
    cmd: python -m pipelines.validate datasets/shards --report outputs/validation.json
    deps:
      - pipelines/validate.py
      - lapp_data
      - datasets/shards
    metrics:
      - outputs/validation.json:
          cache: false
