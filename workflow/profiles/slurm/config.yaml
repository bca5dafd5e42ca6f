# A SLURM cluster through Snakemake's executor plugin (pip install -e '.[cluster]'):
#   snakemake --profile workflow/profiles/slurm --config experiment=paper
# Snakemake itself runs on the login node and submits one job per rule instance; the light
# rules (Snakefile: localrules) run there too. Site settings are placeholders: uncomment and
# fill in the account, partitions and GPU model of your cluster. Without accounting (no sacct),
# add --slurm-status-command squeue --slurm-no-account.
# Run for real, as written here, by tests/e2e/test_slurm.py on a one-node test cluster
# (scripts/slurm_cluster.py; docs/cluster.md says what that node stands in for).
executor: slurm
jobs: 50                    # jobs queued or running at once
latency-wait: 60            # shared file systems show a job's outputs late
retries: 1                  # a preempted or failed job is submitted once more (training resumes from last.pt)
rerun-incomplete: true
keep-going: true            # one failed run of the grid does not stop the other eleven
show-failed-logs: true

default-resources:
  # slurm_account: "my_account"
  # slurm_partition: "cpu"
  mem_mb: 4000
  runtime: 60               # minutes
  cpus_per_task: 2

set-resources:
  capture:                  # the simulator: CPU only (a real rig captures on the machine at the robot)
    mem_mb: 8000
    runtime: 240
  dataset:
    mem_mb: 16000
    runtime: 120
  train:                    # one GPU per run of the grid: ~2 h a run at the paper's 300 epochs on a GTX 1080 Ti-class GPU
    # slurm_partition: "gpu"
    # gpu_model: "a100"
    gpu: 1
    cpus_per_task: 8
    mem_mb: 32000
    runtime: 720
  evaluate:
    # slurm_partition: "gpu"
    gpu: 1
    cpus_per_task: 4
    mem_mb: 8000
    runtime: 30

set-threads:
  train: 8
  evaluate: 4
