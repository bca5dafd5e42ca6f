# Helpers of the workflow: the Hydra-composed config, the layout of its files, the grid, the stages.
import hashlib
import json
import shlex
import sys
from pathlib import Path

from omegaconf import OmegaConf

from eegexp.artifacts.layout import SESSIONS, Layout, run_name
from eegexp.config import compose, overrides_from_mapping
from eegexp.stages import STAGES, code_closure

# every --config entry is a Hydra override (nested ones as dotted keys), so Snakemake and the
# stage apps compose one tree: --config experiment=paper paths='{results: /data}'
OVERRIDES = overrides_from_mapping(config)
CFG = compose(OVERRIDES, config_dir=Path(workflow.basedir) / "conf")
ROOT = CFG.paths.root
L = Layout(ROOT)  # every path of the study (eegexp/artifacts/layout.py)
PYTHON = shlex.quote(sys.executable)
HYDRA_ARGS = " ".join(shlex.quote(o) for o in OVERRIDES)
RUN = "{arch}-{modality}-{target}"  # a run of the grid, as wildcards (artifacts.layout.run_name)

CONDA_ENV = "../envs/eegexp.yaml"


def stage(name):
    """Command line of a stage's Hydra app (the STAGES registry) with this run's overrides."""
    return f"{PYTHON} -m eegexp.{STAGES[name].module} {HYDRA_ARGS}"


def stage_code(name):
    """The source files a stage runs (its import closure): a change to any reruns its jobs."""
    return [str(p) for p in code_closure(f"eegexp.stages.{STAGES[name].module}")]


def config_hash(*keys):
    """Hash of config sections, used as a param so that a change there reruns the job."""
    parts = {}
    for k in keys:
        node = OmegaConf.select(CFG, k)
        parts[k] = OmegaConf.to_container(node, resolve=True) if OmegaConf.is_config(node) else node
    return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()[:16]


def grid_runs():
    """The runs of the grid (arch x modality x target from the config)."""
    g = CFG.grid
    return [run_name(a, m, t) for a in g.archs for m in g.modalities for t in g.targets]


def run_outputs(name):
    """A file of every run of the grid, e.g. run_outputs("metrics")."""
    return [getattr(L.run(r), name) for r in grid_runs()]


def capture_outputs(sessions=SESSIONS):
    return [L.capture(s).frames_csv for s in sessions]
