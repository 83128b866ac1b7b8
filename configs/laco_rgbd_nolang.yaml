# The no-language baseline of Table 1: the RGB-D network trained without
# language (no text tokens), so it can only say "collides or not".
model:
  rgbd_network:
    use_language: false
    phrase_thresholds: false  # no phrases to match
  colour_weight: 0.0       # no sentence space to align colours in (its category loss is a linear head)
trainer:
  default_root_dir: outputs/train/laco_rgbd_nolang
  logger:
    class_path: dvclive.lightning.DVCLiveLogger
    init_args:
      dir: outputs/train/laco_rgbd_nolang/dvclive
      save_dvc_exp: false
      dvcyaml: null
  callbacks:
    - class_path: lightning.pytorch.callbacks.TQDMProgressBar
      init_args:
        refresh_rate: 25
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        dirpath: outputs/train/laco_rgbd_nolang/checkpoints
        filename: best
        monitor: val/loss
        mode: min
        save_last: true
