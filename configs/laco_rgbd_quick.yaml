# The CPU profile's default LACO: RGB-D (lapp_model.rgbd.network). Trains on the default
# dataset (`dvc repro`) inside `make run` on 2 cores. The frozen MiniLM text encoder (pip) reads
# the prompt; the scene enters as the depth image's points in the robot base frame with their
# colour (lapp_model.rgbd.scene_points), so no image tower is trained or needed.
seed_everything: 0
trainer:
  max_steps: 1200
  val_check_interval: 400
  check_val_every_n_epoch: null
  log_every_n_steps: 50
  accelerator: cpu
  devices: 1
  enable_model_summary: false
  default_root_dir: outputs/train/laco_rgbd_quick
  logger:
    class_path: dvclive.lightning.DVCLiveLogger
    init_args:
      dir: outputs/train/laco_rgbd_quick/dvclive
      save_dvc_exp: false
      dvcyaml: null
  callbacks:
    - class_path: lightning.pytorch.callbacks.TQDMProgressBar
      init_args:
        refresh_rate: 25
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        dirpath: outputs/train/laco_rgbd_quick/checkpoints
        filename: best
        monitor: val/loss
        mode: min
        save_last: true
model:
  text_encoder:
    kind: sentence_transformers
    trainable: false
    granularity: phrases   # one sentence embedding per phrase: what phrase_similarity grounds with
    phrase_template: "a photo of a {}."  # how a phrase is worded to find the anchors it means (rgbd_network.snap)
  rgbd_network:
    d_point: 64
    neighbours: 10
    point_layers: 2
    n_heads: 4
    use_language: true
    grounding: phrase_similarity
    phrase_thresholds: true  # each phrase's own match threshold, learned from its embedding (rgbd_network)
    near_points: 96        # each link point counts its 96 nearest of the 384 points (rgbd_network.RgbdNetworkConfig)
  point_weight: 2.0        # the grounding loss (sim masks, training only) counts twice
  category_weight: 0.5     # and each object point's alignment with its category's name (training only)
  colour_weight: 0.3       # plus its colour against its name's other colours, at 0.3 of that (lapp_model.training.module)
  augmentation:            # training steps only: each frame turned about the base z axis with the first
    yaw_deg: 45.0          # joint (labels unchanged), and re-lit (lapp_model.rgbd.augmentation)
    brightness: 0.15
  lr: 2.0e-3
  lr_min: 1.0e-5
  weight_decay: 1.0e-4
  aux_weight: 1.0
  warmup_steps: 60
data:
  shards: datasets/shards
  batch_size: 64
  contexts_per_batch: 32   # 32 (image, prompt) contexts ...
  states_per_context: 16   # ... x 16 of each context's states (drawn afresh every time)
  contexts_per_image: 2    # 16 images x 2 prompts: each image's points are encoded once per batch
  num_workers: 0          # batches are indices into the point bank: loader processes would only
                           # take cores from the training step
  collision_weight: 3.0
  max_val_samples: 5000
