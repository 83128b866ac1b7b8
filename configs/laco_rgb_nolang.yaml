# The no-language baseline of Table 1: the quick profile's network trained without
# language (no text tokens), so it can only say "collides or not".
model:
  network:
    use_language: false
trainer:
  default_root_dir: outputs/train/laco_rgb_nolang
  logger:
    class_path: dvclive.lightning.DVCLiveLogger
    init_args:
      dir: outputs/train/laco_rgb_nolang/dvclive
      save_dvc_exp: false
      dvcyaml: null
  callbacks:
    - class_path: lightning.pytorch.callbacks.TQDMProgressBar
      init_args:
        refresh_rate: 25
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        dirpath: outputs/train/laco_rgb_nolang/checkpoints
        filename: best
        monitor: val/loss
        mode: min
        save_last: true
