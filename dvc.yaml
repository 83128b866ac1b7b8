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
