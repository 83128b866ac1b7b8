# The CPU profile: trains on the default dataset (`dvc repro`) in <= 15 minutes on 2 cores.
# Frozen pretrained text encoder (all-MiniLM-L6-v2 shipped by pip, features cached once),
# a small from-scratch image tower trained end to end, and a 2-layer 256-wide network.
seed_everything: 0
trainer:
  max_steps: 1500
  val_check_interval: 500
  check_val_every_n_epoch: null
  log_every_n_steps: 50
  accelerator: cpu
  devices: 1
  enable_model_summary: false
  default_root_dir: outputs/train/laco_rgb_quick
  logger:
    class_path: dvclive.lightning.DVCLiveLogger
    init_args:
      dir: outputs/train/laco_rgb_quick/dvclive
      save_dvc_exp: false
      dvcyaml: null
  callbacks:
    - class_path: lightning.pytorch.callbacks.TQDMProgressBar
      init_args:
        refresh_rate: 25
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        dirpath: outputs/train/laco_rgb_quick/checkpoints
        filename: best
        monitor: val/loss
        mode: min
        save_last: true
model:
  image_encoder:
    kind: scratch
    image_size: 96
    patch_size: 12
    width: 128
    layers: 2
    heads: 4
    trainable: true
  text_encoder:
    kind: sentence_transformers
    trainable: false
  network:
    d_model: 192
    n_layers: 2
    n_heads: 6
    state_hidden: [256, 256]
    head_hidden: [256, 128]
    attention: context_cached
    readout: state         # heads read the state token (lapp_model.rgb.network explains why)
    # Link positions from the xArm7's DH table beside [q, sin q, cos q] (not in the paper;
    # lapp_model.core.kinematics explains why; tests check the numbers against lapp_sim).
    state_features: kinematic
    kinematics:
      d: [0.267, 0.0, 0.293, 0.0, 0.3425, 0.0, 0.097]
      a: [0.0, 0.0, 0.0, 0.0525, 0.0775, 0.0, 0.076]
      alpha: [0.0, -1.5707963267948966, 1.5707963267948966, 1.5707963267948966, 1.5707963267948966,
              1.5707963267948966, -1.5707963267948966]
      tool_length: 0.12
      subdivisions: 3      # two more points along each link
  lr: 5.0e-4
  lr_min: 1.0e-6
  weight_decay: 0.01
  aux_weight: 1.0
  warmup_steps: 100
data:
  shards: datasets/shards
  batch_size: 64
  contexts_per_batch: 32   # grouped training: 32 (image, prompt) contexts ...
  states_per_context: 32   # ... x 32 of each context's states (drawn afresh every time)
  num_workers: 2
  collision_weight: 3.0
  max_val_samples: 5000
