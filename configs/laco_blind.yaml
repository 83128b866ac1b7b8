# The blind network of Table 1, on top of configs/laco_rgb_quick.yaml: the RGB LACO's network
# trained on the same data with no scene at all. It reads the prompt and the state; in place of
# the image one learned token (LacoNetworkConfig.use_image: false), so what it scores is what
# the prompt and the arm's configuration alone predict. A LACO that scores like it has learned
# nothing from its scene.
#
# LacoModel always has an image tower; the blind network never reads it, so it is the smallest
# frozen one (its tokens are computed once and cached, and cost nothing per step).
# Why not the RGB-D network with an empty scene: its prompt reaches the collision head only
# through the scene's points, so with no points it would read neither scene nor prompt.
model:
  image_encoder:
    kind: scratch
    image_size: 32
    patch_size: 16
    width: 32
    layers: 1
    heads: 2
    trainable: false
  network:
    use_image: false
trainer:
  default_root_dir: outputs/train/laco_blind
  logger:
    class_path: dvclive.lightning.DVCLiveLogger
    init_args:
      dir: outputs/train/laco_blind/dvclive
      save_dvc_exp: false
      dvcyaml: null
  callbacks:
    - class_path: lightning.pytorch.callbacks.TQDMProgressBar
      init_args:
        refresh_rate: 25
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        dirpath: outputs/train/laco_blind/checkpoints
        filename: best
        monitor: val/loss
        mode: min
        save_last: true
data:
  num_workers: 0           # batches are token indices: loader processes would only take cores
