# Backbone ablation: the quick profile with a from-scratch text tower instead of the
# pretrained MiniLM (the paper's "from scratch" language row).
model:
  text_encoder:
    kind: scratch
    trainable: true
    width: 128
    layers: 2
    heads: 4
    context_length: 32
trainer:
  default_root_dir: outputs/train/laco_scratch_text
  logger:
    class_path: dvclive.lightning.DVCLiveLogger
    init_args:
      dir: outputs/train/laco_scratch_text/dvclive
      save_dvc_exp: false
      dvcyaml: null
  callbacks:
    - class_path: lightning.pytorch.callbacks.TQDMProgressBar
      init_args:
        refresh_rate: 25
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        dirpath: outputs/train/laco_scratch_text/checkpoints
        filename: best
        monitor: val/loss
        mode: min
        save_last: true
