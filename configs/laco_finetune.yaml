# Fine-tuning the RGB-D LACO on real scenes (issue 14 item 3, the paper's §4.1: a twin-trained model
# fine-tuned on ~20 real scenes):
#
#   python -m lapp_model fit -c configs/laco_finetune.yaml --model.init_from models/NAME
#
# NAME is an export of configs/laco_rgbd_quick.yaml's network (any released one: the export's
# safetensors + config.json, no checkpoint needed). The model section must describe the export's
# network and text encoder field for field (a difference is refused, naming the export's config.json
# and the field); the export's anchor phrases are kept and the fine-tuning data's added.
# What differs from laco_rgbd_quick.yaml: a fifth of its learning rate, 200 steps instead of 1200,
# the point encoder frozen (its geometry is what sim teaches well; grounding and the collision head
# adapt to the real sensor), and every batch half real, half twin scenes so that it does not forget
# sim. The dataset holds both: build_shards --episodes datasets/real datasets/sim_twin.
seed_everything: 0
trainer:
  max_steps: 200
  val_check_interval: 100
  check_val_every_n_epoch: null
  log_every_n_steps: 25
  accelerator: cpu
  devices: 1
  enable_model_summary: false
  default_root_dir: outputs/train/laco_finetune
  logger:
    class_path: dvclive.lightning.DVCLiveLogger
    init_args:
      dir: outputs/train/laco_finetune/dvclive
      save_dvc_exp: false
      dvcyaml: null
  callbacks:
    - class_path: lightning.pytorch.callbacks.TQDMProgressBar
      init_args:
        refresh_rate: 25
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        dirpath: outputs/train/laco_finetune/checkpoints
        filename: best
        monitor: val/loss
        mode: min
        save_last: true
model:
  init_from: null          # the export to start from: --model.init_from models/NAME (required in practice)
  freeze: [point_in, edges]  # the point encoder (lapp_model.rgbd.network: input MLP and EdgeConv layers)
  text_encoder:
    kind: sentence_transformers
    trainable: false
    granularity: phrases
    phrase_template: "a photo of a {}."  # how a phrase is worded to find the anchors it means (rgbd_network.snap)
  rgbd_network:            # as configs/laco_rgbd_quick.yaml: must equal the export's network
    d_point: 64
    neighbours: 10
    point_layers: 2
    n_heads: 4
    use_language: true
    grounding: phrase_similarity
    phrase_thresholds: true  # each phrase's own match threshold, learned from its embedding (rgbd_network)
    near_points: 96        # each link point counts its 96 nearest of the 384 points (rgbd_network.RgbdNetworkConfig)
  point_weight: 2.0
  category_weight: 0.5
  lr: 4.0e-4               # laco_rgbd_quick's 2e-3 / 5
  lr_min: 1.0e-5
  weight_decay: 1.0e-4
  aux_weight: 1.0
  warmup_steps: 20
data:
  shards: datasets/shards_real
  batch_size: 64
  train_splits: [real_train, twin_train]
  split_weights:           # each split's share of every batch's images, whatever their sizes
    real_train: 1.0
    twin_train: 1.0
  val_splits: [real_val, twin_val]
  test_splits: [real_test, twin_test]
  contexts_per_batch: 32
  states_per_context: 16
  contexts_per_image: 2
  num_workers: 0
  collision_weight: 3.0
  max_val_samples: 5000
