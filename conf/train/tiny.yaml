# A few quick epochs for CI and laptops.
epochs: 2
batch_size: 4
lr: 1.0e-4
lr_step_epochs: 1
lr_gamma: 0.5
loss: mse
val_fraction: 0.25
device: auto             # cuda when there is one (with channels_last), else cpu
precision: auto          # bf16 autocast on a GPU, or on a CPU with bf16 units (AVX-512 BF16, AMX); else fp32
channels_last: true
max_steps_per_epoch: null
dataset_dir: ${layout:dataset,train}
seed: ${seed}
