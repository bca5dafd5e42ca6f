# eegexp: the whole study as one DAG. The grid and every setting come from conf/ (Hydra);
# pass Hydra overrides as --config key=value, e.g.
#   snakemake --cores 2 --config experiment=paper
#   snakemake --cores 2 --config paths="{results: /data/eegexp}" capture="{sessions: {train: {n_frames: 500}}}"
from snakemake.utils import min_version

min_version("9.0")


report: "workflow/report/workflow.rst"


include: "workflow/rules/common.smk"


wildcard_constraints:
    session="|".join(SESSIONS),
    split="|".join(SPLITS),
    arch="|".join(CFG.grid.archs),
    modality="|".join(CFG.grid.modalities),
    target="|".join(CFG.grid.targets),
    mode="adapted|scratch|reference",
    k="[0-9]+|all",


include: "workflow/rules/capture.smk"
include: "workflow/rules/calibrate.smk"
include: "workflow/rules/labels.smk"
include: "workflow/rules/train.smk"
include: "workflow/rules/report.smk"
include: "workflow/rules/localize.smk"
include: "workflow/rules/adapt.smk"


# A rule this run caches between workflows (--cache, CACHED) runs without its benchmark: Snakemake
# refuses both on one rule, since a result taken from the cache has no run time to record.
for name in CACHED:
    if hasattr(rules, name):
        getattr(rules, name).rule._benchmark = None


# light jobs run where snakemake runs (a cluster's login node), not as cluster jobs
localrules:
    all,
    annotate,
    annotate_session,
    manual,
    manual_session,
    calibrate,
    label_quality,
    report,
    track,


rule all:
    default_target: True
    input:
        capture_outputs(),
        L.handeye,
        [L.labels(s) for s in HEAD_SESSIONS],
        L.label_quality,
        L.report.file("table1.md"),
        [L.tracking.runs] if CFG.tracking.mlflow or CFG.tracking.tensorboard else [],
        [L.localize(s).summary for s in CFG.localize.sessions],
        adapt_outputs(),


# the start-up and exit workarounds (eegexp/speedups.py): no exit-time garbage collection over what
# the imports and the parse made (what the run adds is frozen in onsuccess/onerror, which dry runs do
# not call), and the scheduler's rate-limit Timer, a non-daemon thread, cancelled once it is done
freeze_at_exit()


# the running jobs' progress (frames captured, epoch and loss) on the console, where it is a terminal
# (eegexp/stages/status.py; EEGEXP_PROGRESS=S: every S seconds, 0: never)
PROGRESS = []


onstart:
    from eegexp.stages.status import follow_in_background

    PROGRESS.append(follow_in_background(Path(ROOT), CFG))
    # the warm processes, one for each thread count of the stage jobs, from which those jobs are
    # forked (eegexp/prefork.py; EEGEXP_PREFORK=0: every job starts by itself)
    PROGRESS.append(start_prefork())


onsuccess:
    [t.stop() for t in PROGRESS if t]
    stop_rate_timers()
    freeze_at_exit()


onerror:
    [t.stop() for t in PROGRESS if t]
    stop_rate_timers()
    freeze_at_exit()
