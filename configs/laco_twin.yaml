# The twin model (issue 14; the paper's §4.1 trains on domain-randomised scenes of a twin of the real
# rig before fine-tuning on real ones): the RGB-D LACO trained on twin scenes only
# (sim_render --split twin --rig FILE: the real set-up's table, calibrated camera and objects),
# before any real recording is seen. An overlay of the fine-tuning profile:
#
#   python -m lapp_model fit -c configs/laco_finetune.yaml -c configs/laco_twin.yaml \
#       --model.init_from models/laco_rgbd_quick
#
# It starts from the general sim model (configs/laco_rgbd_quick.yaml's export) rather than from
# scratch: the point encoder's geometry carries over, and 200 steps on 2 cores learn the rig's
# objects, where a from-scratch twin model would cost the general model's 1,200 steps again
# (make run's budget). Nothing is frozen (new objects, table and camera), at half the general
# model's learning rate; only twin splits are read. configs/laco_finetune.yaml then starts from
# this model's export.
trainer:
  max_steps: 200
  default_root_dir: outputs/train/laco_twin
  logger:
    class_path: dvclive.lightning.DVCLiveLogger
    init_args:
      dir: outputs/train/laco_twin/dvclive
      save_dvc_exp: false
      dvcyaml: null
  callbacks:
    - class_path: lightning.pytorch.callbacks.TQDMProgressBar
      init_args:
        refresh_rate: 25
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        dirpath: outputs/train/laco_twin/checkpoints
        filename: best
        monitor: val/loss
        mode: min
        save_last: true
model:
  freeze: []
  lr: 1.0e-3               # laco_rgbd_quick's 2e-3 / 2
data:
  train_splits: [twin_train]
  split_weights: null
  val_splits: [twin_val]
  test_splits: [twin_test]
