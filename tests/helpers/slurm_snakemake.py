"""``python -m snakemake ARGS`` with the SLURM executor's status checks every
``--slurm-init-seconds-before-status-checks`` seconds, for the cluster tests.

The executor plugin waits 10 s longer after each check that saw no job end (up to 180 s): right for a
cluster's jobs of hours, but the test cluster's jobs take seconds, and Snakemake noticed each one's end
15-23 s late (a one-run DAG from nothing spent about 100 s of its 166 s waiting so). The jobs, their
outputs and the profile are as a user runs them; only how often Snakemake asks SLURM changes.
"""

import sys

from snakemake.cli import main
from snakemake_executor_plugin_slurm import Executor


def _interval(executor) -> float:
    return executor.workflow.executor_settings.init_seconds_before_status_checks


Executor.next_seconds_between_status_checks = property(_interval, lambda executor, seconds: None)

if __name__ == "__main__":
    sys.exit(main())
