# The RGB-D LACO at the paper's data size (5,000 scenes x 20-30 images; `params_paper.yaml`-style
# data: `dvc exp run -S sim.train_scenes=5000 -S sim.frames_per_scene=20`), on one GPU. The
# same model as configs/laco_rgbd_quick.yaml, wider and trained longer. CLIP's text tower
# (pretrained weights under $LAPP_WEIGHTS_DIR) may replace MiniLM with text_encoder.kind open_clip
# and rgbd_network.grounding cross_attention (phrase embeddings are MiniLM's, sentence-transformers).
#
# Several GPUs (DDP, NCCL; untested here: the project's machine has no GPU, DDP itself is tested on
# 2 CPU processes with gloo in tests/lapp_model/test_ddp_training.py):
#   python -m lapp_model fit -c configs/laco_rgbd_gpu.yaml --trainer.strategy ddp --trainer.devices N
# The data: numbers are per rank: each of the N processes draws its own batch of contexts_per_batch
# contexts x states_per_context states (the effective batch is N times that), starts num_workers
# loader processes and holds its own copy of the shard index and point bank in host memory. An epoch
# is split between the ranks (lapp_model.training.datamodule.RankShard), validation too (its metrics are of the
# whole set). max_steps, val_check_interval and warmup_steps count optimiser steps, each of which
# now sees N batches: the same max_steps trains on N times the data (divide the three by N to keep
# this profile's data budget). lr is not scaled: it was chosen for one GPU's batch; a larger batch
# usually takes a larger lr (linearly or by sqrt(N), with the warmup) -- not measured here.
seed_everything: 0
trainer:
  max_steps: 60000
  val_check_interval: 2000
  check_val_every_n_epoch: null
  log_every_n_steps: 50
  accelerator: gpu
  devices: 1               # --trainer.devices N --trainer.strategy ddp for N GPUs (see the top)
  precision: bf16-mixed
  enable_model_summary: false
  default_root_dir: outputs/train/laco_rgbd_gpu
  logger:
    class_path: dvclive.lightning.DVCLiveLogger
    init_args:
      dir: outputs/train/laco_rgbd_gpu/dvclive
      save_dvc_exp: false
      dvcyaml: null
  callbacks:
    - class_path: lightning.pytorch.callbacks.TQDMProgressBar
      init_args:
        refresh_rate: 25
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        dirpath: outputs/train/laco_rgbd_gpu/checkpoints
        filename: best
        monitor: val/loss
        mode: min
        save_last: true
model:
  text_encoder:
    kind: sentence_transformers
    trainable: false
    granularity: phrases
    phrase_template: "a photo of a {}."  # how a phrase is worded to find the anchors it means (rgbd_network.snap)
  rgbd_network:
    d_point: 128
    neighbours: 16
    point_layers: 3
    n_heads: 8
    head_hidden: [256, 128]
    use_language: true
    grounding: phrase_similarity
    phrase_thresholds: true  # each phrase's own match threshold, learned from its embedding (rgbd_network)
  point_weight: 2.0        # the grounding loss (sim masks, training only) counts twice
  category_weight: 0.5     # and each object point's alignment with its category's name (training only)
  colour_weight: 0.3       # plus its colour against its name's other colours, at 0.3 of that (lapp_model.training.module)
  augmentation:            # training steps only: each frame turned about the base z axis with the first
    yaw_deg: 45.0          # joint (labels unchanged), and re-lit (lapp_model.rgbd.augmentation)
    brightness: 0.15
  lr: 1.0e-3
  lr_min: 1.0e-5
  weight_decay: 1.0e-4
  aux_weight: 1.0
  warmup_steps: 1000
data:
  shards: datasets/shards
  batch_size: 64
  contexts_per_batch: 128
  states_per_context: 32
  num_workers: 4
  collision_weight: 3.0
  max_val_samples: 50000
