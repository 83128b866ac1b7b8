# The paper's settings (appendix hyperparameter table), for a GPU:
# CLIP ViT-B/16 image tokens (197 x 768) and CLIP text tokens, both frozen (features cached
# once per image and prompt), 4 layers x 16 heads x 768, state MLP 4096 x 3, heads 512/256,
# batch 32, 300k steps, AdamW lr 3e-5, weight decay 0.1, cosine decay to 1e-7.
# Needs the pretrained weights on disk (see lapp_model/backbones: $LAPP_WEIGHTS_DIR).
seed_everything: 0
trainer:
  max_steps: 300000
  val_check_interval: 5000
  check_val_every_n_epoch: null
  log_every_n_steps: 100
  accelerator: auto
  devices: 1
  precision: 32-true
  default_root_dir: outputs/train/laco_paper
  logger:
    class_path: dvclive.lightning.DVCLiveLogger
    init_args:
      dir: outputs/train/laco_paper/dvclive
      save_dvc_exp: false
      dvcyaml: null
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        dirpath: outputs/train/laco_paper/checkpoints
        filename: best
        monitor: val/loss
        mode: min
        save_last: true
model:
  image_encoder:
    kind: open_clip
    model: ViT-B-16
    pretrained: openai
    trainable: false
  text_encoder:
    kind: open_clip
    model: ViT-B-16
    pretrained: openai
    trainable: false
  network:
    d_model: 768
    n_layers: 4
    n_heads: 16
    state_hidden: [4096, 4096, 4096]
    head_hidden: [512, 256]
    attention: context_cached
  lr: 3.0e-5
  lr_min: 1.0e-7
  weight_decay: 0.1
  aux_weight: 1.0
data:
  shards: datasets/shards
  batch_size: 32
  num_workers: 4
  collision_weight: 3.0
