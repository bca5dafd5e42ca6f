"""Each Python process's CPU seconds, appended at its exit to ``$EEGEXP_PROC_CPU`` (one JSON line): put
this folder on ``PYTHONPATH`` for a run (``bench/proc_cpu.py`` says how, and sums what it wrote). Every
process started under it records itself, the stage jobs Snakemake and SLURM start included; a process
killed by a signal records nothing."""

import os

if os.environ.get("EEGEXP_PROC_CPU"):
    import atexit
    import json
    import resource
    import sys
    import time

    _T0 = time.time()

    def _record():
        me = resource.getrusage(resource.RUSAGE_SELF)
        kids = resource.getrusage(resource.RUSAGE_CHILDREN)
        row = {"pid": os.getpid(), "ppid": os.getppid(), "argv": sys.argv[:8], "orig_argv": sys.orig_argv[:8],
               "start": _T0, "wall": time.time() - _T0, "cpu": me.ru_utime + me.ru_stime,
               "children_cpu": kids.ru_utime + kids.ru_stime}
        with open(os.environ["EEGEXP_PROC_CPU"], "a") as f:  # one short write: processes' lines do not interleave
            f.write(json.dumps(row) + "\n")

    atexit.register(_record)
