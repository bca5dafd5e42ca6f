# The paper's schedule (2.3): MSE, Adam 1e-5, batch 10, 300 epochs, lr halved every 50.
epochs: 300
batch_size: 10
lr: 1.0e-5
lr_step_epochs: 50
lr_gamma: 0.5
loss: mse
val_fraction: 0.1
crop_margin_px: 20
device: auto
