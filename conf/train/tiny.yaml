# A few quick epochs for CI and laptops.
epochs: 2
batch_size: 4
lr: 1.0e-4
lr_step_epochs: 1
lr_gamma: 0.5
loss: mse
val_fraction: 0.25
crop_margin_px: 10
device: auto
