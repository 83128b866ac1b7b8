# Default (small, CPU) profile of the pipeline. `dvc repro` reads this; later issues add
# the dataset, training, evaluation and planning stages.
preview:
  seed: 0
  scenes: 6
  split: train
