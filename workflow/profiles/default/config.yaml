# Local runs: snakemake --profile workflow/profiles/default [--config experiment=...]
# (Snakemake loads a profile by itself only from profiles/default beside the Snakefile; this one is
# asked for, so a plain `snakemake` keeps Snakemake's own defaults.) The keys are Snakemake's options.
cores: 2                    # CPU cores for all jobs together; `--cores all` uses every core
# resources:                # what this machine has: jobs asking for more wait (see the rules' resources:)
#   gpu: 1                  # one GPU: the 12 trainings of the grid then run one after the other
#   mem_mb: 24000
keep-going: false           # true: a failed run of the grid does not stop the others
rerun-incomplete: true      # a job killed midway is redone (training resumes from its last.pt)
printshellcmds: false
show-failed-logs: true      # print the log of a failed job (results/E/logs/*.log)
