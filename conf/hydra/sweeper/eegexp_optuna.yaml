# @package hydra.sweeper
# The training settings searched by Optuna (TPE), its objective a run's best validation loss
# (train.json: best_val_loss, the loss over the validation frames' normalized targets); one run of the
# grid at a time, each trial trained in a folder of its own (multirun/train/<trial>/):
#   python -m eegexp train -m experiment=learn model=densenet121 modality=rgbd target=3d \
#       hydra/sweeper=eegexp_optuna hydra.sweeper.n_trials=20
# The best values are written to multirun/train/optimization_results.yaml. With
# hydra/launcher=eegexp_slurm the trials of a batch (n_jobs) run as one SLURM job array.
defaults:
  - optuna

direction: minimize
study_name: eegexp-train
storage: null               # in memory; sqlite:///<file> keeps a study across commands
n_trials: 12
n_jobs: 1                   # trials per batch (side by side under a parallel launcher)
sampler:
  seed: ${seed}
params:
  train.lr: tag(log, interval(1.0e-5, 1.0e-2))
  train.batch_size: choice(4, 8, 10, 16)
  train.lr_gamma: interval(0.1, 1.0)
