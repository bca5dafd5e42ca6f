# The paper's schedule (2.3): MSE, Adam 1e-5, batch 10, 300 epochs, lr halved every 50. Those values
# are the defaults of the train section, declared once with their checks in eegexp/learn/settings.py.
dataset_dir: ${layout:dataset,train}
seed: ${seed}
