# Helpers of the workflow: the Hydra-composed config, the grid, input functions.
import hashlib
import json
import shlex
import sys
from pathlib import Path

from omegaconf import OmegaConf

from eegexp.config import SESSIONS, compose, overrides_from_mapping

# every --config entry is a Hydra override (nested ones as dotted keys), so Snakemake and the
# stage apps compose one tree: --config experiment=paper paths='{results: /data}'
OVERRIDES = overrides_from_mapping(config)
CFG = compose(OVERRIDES, config_dir=Path(workflow.basedir) / "conf")
ROOT = CFG.paths.root
PYTHON = shlex.quote(sys.executable)
HYDRA_ARGS = " ".join(shlex.quote(o) for o in OVERRIDES)
PKG = Path(workflow.basedir) / "eegexp"

CONDA_ENV = "../envs/eegexp.yaml"


def stage(name):
    """Command line of a stage's Hydra app with this run's overrides."""
    return f"{PYTHON} -m eegexp.{name} {HYDRA_ARGS}"


def config_hash(*keys):
    """Hash of config sections, used as a param so that a change there reruns the job."""
    parts = {}
    for k in keys:
        node = OmegaConf.select(CFG, k)
        parts[k] = OmegaConf.to_container(node, resolve=True) if OmegaConf.is_config(node) else node
    return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()[:16]


def sources(*names):
    """Package files a rule's results depend on (a code change reruns the rule)."""
    files = set()
    for n in names:
        path = PKG / n
        files.update(str(p) for p in path.glob("*.py")) if path.is_dir() else files.add(str(path))
    return sorted(files)


def run_outputs(name):
    """A file of every run of the grid (arch x modality x target from the config)."""
    return expand(f"{ROOT}/runs/{{arch}}-{{modality}}-{{target}}/{name}", arch=CFG.grid.archs,
                  modality=CFG.grid.modalities, target=CFG.grid.targets)


def capture_outputs(sessions=SESSIONS):
    return expand(f"{ROOT}/capture/{{session}}/frames.csv", session=sessions)
