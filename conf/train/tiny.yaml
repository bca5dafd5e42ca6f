# A few quick epochs for CI and laptops; every other key as the paper's (eegexp/learn/settings.py).
epochs: 2
batch_size: 4
lr: 1.0e-4
lr_step_epochs: 1
val_fraction: 0.25
dataset_dir: ${layout:dataset,train}
seed: ${seed}
