# Helpers of the workflow: the Hydra-composed config, the layout of its files, the grid, the stages.
from collections import Counter
import os
import shlex
import sys
from pathlib import Path

from eegexp.artifacts.layout import DATASET_ARRAYS, Layout, adapt_variant, run_name
from eegexp.config import annotated_sessions, head_sessions, overrides_from_mapping, reference_session, uses_phantom
from eegexp import prefork
from eegexp.speedups import freeze_at_exit, stop_rate_timers
from eegexp.stages import STAGES
from eegexp.stages.reads import READS
from eegexp.workflow import WorkflowCache, stage_closure

# every --config entry is a Hydra override (nested ones as dotted keys), so Snakemake and the
# stage apps compose one tree: --config experiment=paper paths='{results: /data}'
OVERRIDES = overrides_from_mapping(config)
PYTHON = shlex.quote(sys.executable)
HYDRA_ARGS = " ".join(shlex.quote(o) for o in OVERRIDES)
RUN = "{arch}-{modality}-{target}"  # a run of the grid, as wildcards (artifacts.layout.run_name)

CONDA_ENV = "../envs/eegexp.yaml"

# the composed tree, the jobs' config digests and the stages' code closures, kept across starts
# (eegexp/workflow.py): with the cache current, a start composes nothing and imports no Hydra
CACHE = WorkflowCache(Path(workflow.basedir), OVERRIDES, Path(".snakemake") / "eegexp" / "workflow_cache")
CFG = CACHE.config()  # validated: a bad override stops here
ROOT = CFG.paths.root
L = Layout(ROOT)  # every path of the study (eegexp/artifacts/layout.py)

# the study's sessions (calib, train, test, and the sessions of other phantoms), the ones with a
# reference annotation of their own, and the splits of the grid's data (dataset.splits)
SESSIONS = list(CFG.capture.sessions)
HEAD_SESSIONS = head_sessions(CFG)
ANNOTATED = annotated_sessions(CFG)
SPLITS = list(CFG.dataset.splits)
TEST_SPLITS = [s for s in SPLITS if s != "train"]


def split_sessions(split):
    return sorted(CFG.dataset.splits[split].sessions)


SIMULATED = CFG.rig.backend == "sim"  # captures with the simulator's truth/ beside their frames


def truth_of(split):
    """On the simulator, the truth of a split's sessions, which its evaluations compare with as well."""
    return [L.capture(s).truth_dir for s in split_sessions(split)] if SIMULATED else []


USES_PHANTOM = uses_phantom(CFG.labels)  # labels beyond the calibration: the phantom stage's model


def phantom_of(session):
    """The phantom model the labels of ``session`` use: its reference session's (labels.refine)."""
    d = L.phantom_dir_of(reference_session(CFG, session))
    return [d.model, d.electrodes] if USES_PHANTOM else []


def reference_of(session):
    """The reference annotation and the capture it was made on, for the labels of ``session``."""
    ref = reference_session(CFG, session)
    return L.reference_of(ref), L.capture(ref).frames_csv


class Command:
    """Command-line text as a param Snakemake leaves out of its rerun check (it cannot serialize it): an
    override that names the outputs, such as the evaluation's split, never reruns a job by itself. (The
    between-workflow cache's hash needs every param of the jobs it reaches as JSON, so not for those; see
    Portable.)"""

    def __init__(self, text):
        self.text = text

    def __str__(self):
        return self.text


class Portable(str):
    """A rule param as Snakemake records it, the same in every checkout and results folder (its rerun
    check; the between-workflow cache's hash, which fails on a value it cannot write as JSON and misses
    on a path of this study), and as the shell command reads it: this run's text. Given by a function,
    so that Snakemake does not fill wildcards into it (which would give back a plain str)."""

    def __new__(cls, recorded, text):
        p = super().__new__(cls, recorded)
        p.text = str(text)
        return p

    def __str__(self):
        return self.text

    def __format__(self, spec):
        return format(self.text, spec)


STUDY = Path(ROOT).absolute()


def study_path(path):
    """A path param: recorded relative to the study's folder (a path outside it as it is), written as it is."""
    p = Path(path)
    try:
        recorded = p.absolute().relative_to(STUDY).as_posix()
    except ValueError:
        recorded = p.as_posix()
    return Portable(recorded, p)


def stage(name):
    """The command line of a stage's Hydra app (the STAGES registry) with this run's overrides, as a
    param recorded as ``eegexp <stage>``: the config a job reads is its ``config`` param (job_config), so
    another spelling of --config (defaults spelled out, overrides reordered) reruns no job. The command
    is ``eegexp <stage>`` forked from this run's warm process where one takes it (eegexp/prefork.py)."""
    cmd = Portable(f"eegexp {name}", f"{PYTHON} -m eegexp.prefork {name} {HYDRA_ARGS}")

    def command(wildcards):
        return cmd

    command.stage = name  # a stage job's (start_prefork counts them)
    return command


def start_prefork():
    """This run's warm processes (eegexp/prefork.py), where they save more than their own start: jobs
    run on this machine (not SLURM's), ``EEGEXP_PREFORK`` is not 0, and one server for each thread count
    that at least two stage jobs to run have (a server's imports read the threads' variables), from which
    those jobs are forked. None where there is none."""
    if (os.environ.get(prefork.ENV) == "0" or workflow.touch
            or getattr(workflow.executor_plugin, "name", None) != "local"):
        return None
    stages = [(min(j.threads, workflow.cores), name) for j in workflow.dag.needrun_jobs()
              if (name := getattr(getattr(j.rule.params, "cmd", None), "stage", None))]
    jobs = Counter(n for n, _ in stages)
    threads = [n for n, count in jobs.items() if count >= 2]
    if not threads:
        return None
    # torch imported first only by the servers that have a job of a stage whose app imports it (a training, say)
    torch = {n for n, name in stages if n in threads and CACHE.imports_torch(f"eegexp.stages.{STAGES[name].module}")}
    try:
        return prefork.start(threads, L.log("prefork"), torch=torch)
    except OSError as e:  # no temporary folder to listen in, say: every job starts by itself
        print(f"eegexp.prefork: not started ({e}); every job starts a process of its own", file=sys.stderr)
        return None


# the rules whose outputs this run keeps in the between-workflow cache (snakemake --cache capture dataset train,
# with SNAKEMAKE_OUTPUT_CACHE; docs/cluster.md)
CACHED = set(workflow.workflow_settings.cache or [])


WILDCARD_OVERRIDES = {"session": "session", "arch": "model", "modality": "modality", "target": "target",
                      "split": "evaluate.split", "mode": "adapt.method.mode", "k": "adapt.method.k"}


def wildcard_override(name, value):
    """The Hydra override a job's wildcard stands for (an adaptation's k ``all``: null, every frame)."""
    return f"{WILDCARD_OVERRIDES[name]}={'null' if (name, value) == ('k', 'all') else value}"


def job_config(name):
    """A param for a stage's jobs: the hash of the resolved config the stage reads (READS[name]),
    composed with the job's wildcards as the job's command composes it."""

    def digest(wildcards):
        wc = dict(wildcards.items())
        extra = tuple(wildcard_override(k, v) for k, v in sorted(wc.items()) if k in WILDCARD_OVERRIDES)
        return CACHE.digest(name, READS[name], extra, wc)

    return digest


def stage_code(name):
    """The source files a stage runs (its import closure): a change to any reruns its jobs."""
    return CACHE.code(name, lambda: stage_closure(STAGES[name].module))


def grid_runs():
    """The runs of the grid (arch x modality x target from the config)."""
    g = CFG.grid
    return [run_name(a, m, t) for a in g.archs for m in g.modalities for t in g.targets]


def run_outputs(name):
    """A file of every run of the grid, e.g. run_outputs("metrics")."""
    return [getattr(L.run(r), name) for r in grid_runs()]


def capture_outputs(sessions=SESSIONS):
    return [L.capture(s).frames_csv for s in sessions]


# the DAG's adaptations (adapt.sessions: a shifted session whose frames a run learns from -> the test
# split it is evaluated on), in adapt.smk; the report reads their evaluations
ADAPT_SESSIONS = dict(CFG.adapt.sessions)


def adapt_variants():
    """The DAG's variants of each adapted run: adapted and scratch at each k, the reference on every frame."""
    modes = list(CFG.adapt.modes)
    out = [adapt_variant(m, k) for m in modes if m != "reference" for k in CFG.adapt.ks]
    return out + ([adapt_variant("reference", None)] if "reference" in modes else [])


def adapt_outputs():
    """The evaluations of every adaptation of the DAG, on its session's test split."""
    return [L.adapt_run(s, r, v).metrics_of(split) for s, split in ADAPT_SESSIONS.items() for r in CFG.adapt.runs
            for v in adapt_variants()]
