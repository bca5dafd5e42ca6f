# Helpers of the workflow: the Hydra-composed config, the layout of its files, the grid, the stages.
import hashlib
import json
import os
import shlex
import sys
from functools import lru_cache
from pathlib import Path

from eegexp.artifacts.layout import SESSIONS, Layout, run_name
from eegexp.config import compose, overrides_from_mapping
from eegexp.stages import STAGES, code_closure, config_digest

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


class Command:
    """A stage's command line with this run's overrides, as a rule's ``cmd`` param. Not a str on
    purpose: Snakemake leaves params it cannot serialize out of its rerun check, so the spelling of
    --config (defaults spelled out, overrides reordered) never reruns a job; what a job computes from
    the config is its ``config`` param (job_config), and tests/e2e holds both to it."""

    def __init__(self, text):
        self.text = text

    def __str__(self):
        return self.text


def stage(name):
    """The command line of a stage's Hydra app (the STAGES registry) with this run's overrides."""
    return Command(f"{PYTHON} -m eegexp.{STAGES[name].module} {HYDRA_ARGS}")


WILDCARD_OVERRIDES = {"session": "session", "arch": "model", "modality": "modality", "target": "target"}


@lru_cache(maxsize=None)
def _job_cfg(extra):
    return compose([*OVERRIDES, *extra], config_dir=Path(workflow.basedir) / "conf")


# Composing a job's config takes 0.3 s, and a grid has a dozen: the digests are kept on disk under a
# key of everything they are computed from (the overrides, every file of conf/, the config code, the
# registry), so a change to any of those recomputes them and an unchanged tree costs nothing.
DIGEST_CACHE = Path(".snakemake") / "eegexp" / "job_config_digests.json"
_base = Path(workflow.basedir)
_sources = [
    *sorted((_base / "conf").rglob("*.yaml")),
    *sorted((_base / "eegexp" / "config").glob("*.py")),
    _base / "eegexp" / "artifacts" / "layout.py",
    _base / "eegexp" / "stages" / "__init__.py",
]
_h = hashlib.sha256(json.dumps(OVERRIDES).encode())
for _p in _sources:
    _h.update(_p.as_posix().encode())
    _h.update(_p.read_bytes())
TREE_KEY = _h.hexdigest()
try:
    _cache = json.loads(DIGEST_CACHE.read_text())
except (OSError, ValueError):
    _cache = {}
DIGESTS = _cache.get(TREE_KEY, {})


def _save_digests():
    kept = {k: v for k, v in list(_cache.items())[-7:] if k != TREE_KEY}  # a few other spellings or trees
    DIGEST_CACHE.parent.mkdir(parents=True, exist_ok=True)
    tmp = DIGEST_CACHE.with_suffix(f".{os.getpid()}.tmp")
    tmp.write_text(json.dumps({**kept, TREE_KEY: DIGESTS}))
    os.replace(tmp, DIGEST_CACHE)


def job_config(name):
    """A param for a stage's jobs: the hash of the resolved config the stage reads (STAGES[name].reads),
    composed with the job's wildcards as the job's command composes it."""

    def digest(wildcards):
        wc = dict(wildcards.items())
        extra = tuple(f"{WILDCARD_OVERRIDES[k]}={v}" for k, v in sorted(wc.items()) if k in WILDCARD_OVERRIDES)
        key = json.dumps([name, extra, sorted(wc.items())])
        if key not in DIGESTS:
            DIGESTS[key] = config_digest(_job_cfg(extra), STAGES[name].reads, **wc)
            _save_digests()
        return DIGESTS[key]

    return digest


def stage_code(name):
    """The source files a stage runs (its import closure): a change to any reruns its jobs."""
    return [str(p) for p in code_closure(f"eegexp.stages.{STAGES[name].module}")]


def grid_runs():
    """The runs of the grid (arch x modality x target from the config)."""
    g = CFG.grid
    return [run_name(a, m, t) for a in g.archs for m in g.modalities for t in g.targets]


def run_outputs(name):
    """A file of every run of the grid, e.g. run_outputs("metrics")."""
    return [getattr(L.run(r), name) for r in grid_runs()]


def capture_outputs(sessions=SESSIONS):
    return [L.capture(s).frames_csv for s in sessions]
