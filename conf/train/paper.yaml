# The paper's schedule (2.3): MSE, Adam 1e-5, batch 10, 300 epochs, lr halved every 50.
epochs: 300
batch_size: 10
lr: 1.0e-5
lr_step_epochs: 50
lr_gamma: 0.5
loss: mse
val_fraction: 0.1
device: auto             # cuda when there is one (with channels_last), else cpu
precision: auto          # bf16 autocast on a GPU, or on a CPU with bf16 units (AVX-512 BF16, AMX); else fp32
channels_last: true
max_steps_per_epoch: null
dataset_dir: ${layout:dataset,train}
seed: ${seed}
