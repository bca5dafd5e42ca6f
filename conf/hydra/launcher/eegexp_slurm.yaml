# @package hydra.launcher
# The training sweep as a SLURM job array, from the same command (pip install -e '.[cluster]'):
#   python -m eegexp train -m experiment=paper model=densenet121,seresnext50 modality=rgb,d,rgbd \
#       target=2d,3d hydra/launcher=eegexp_slurm
# one array task per run of the grid, one GPU each. Site settings are placeholders.
defaults:
  - submitit_slurm

timeout_min: 720            # ~2 h a run at the paper's 300 epochs on a GTX 1080 Ti-class GPU; margin for slower nodes
nodes: 1
tasks_per_node: 1
gpus_per_node: 1
cpus_per_task: 8
mem_gb: 32
array_parallelism: 12       # the whole grid at once where the queue allows
name: eegexp-${hydra.job.name}
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
# partition: gpu
# account: my_account
# qos: normal
# additional_parameters: {constraint: "a100"}
