# Local runs (snakemake picks this profile up by default from workflow/profiles/default).
# Everything here can be given on the command line instead; the values are Snakemake's options.
cores: 2                    # CPU cores for all jobs together; `--cores all` uses every core
# resources:                # what this machine has: jobs asking for more wait (see the rules' resources:)
#   gpu: 1                  # one GPU: the 12 trainings of the grid then run one after the other
#   mem_mb: 24000
keep-going: false           # true: a failed run of the grid does not stop the others
rerun-incomplete: true      # a job killed midway is redone (training resumes from its last.pt)
printshellcmds: false
show-failed-logs: true      # print the log of a failed job (results/E/logs/*.log)
