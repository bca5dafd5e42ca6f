# Helpers of the workflow: the Hydra-composed config, the layout of its files, the grid, the stages.
import gc
import hashlib
import importlib.util
import json
import os
import shlex
import sys
import threading
from functools import lru_cache
from pathlib import Path

from eegexp.artifacts.layout import Layout, run_name
from eegexp.config import annotated_sessions, head_sessions, overrides_from_mapping, reference_session, uses_phantom
from eegexp.stages import STAGES, code_closure, config_digest
from omegaconf import OmegaConf

# every --config entry is a Hydra override (nested ones as dotted keys), so Snakemake and the
# stage apps compose one tree: --config experiment=paper paths='{results: /data}'
OVERRIDES = overrides_from_mapping(config)
PYTHON = shlex.quote(sys.executable)
HYDRA_ARGS = " ".join(shlex.quote(o) for o in OVERRIDES)
RUN = "{arch}-{modality}-{target}"  # a run of the grid, as wildcards (artifacts.layout.run_name)

CONDA_ENV = "../envs/eegexp.yaml"

# What every start of Snakemake computes from the config tree and the code, kept on disk: composing
# the config (0.6 s), each job's config digest (0.3 s each, a dozen in a grid) and each stage's code
# closure (0.4 s for all) would otherwise cost every `snakemake` call, a dry run or a report rebuild,
# a second and more. Each entry is keyed by everything it is computed from: the composed config and
# the digests by the overrides, every file of conf/, the config code, the registry and Hydra's
# version; the closures by the content of every eegexp source file. A change to any of those
# recomputes them; a failed composition is never kept, so a bad override fails as before. With the
# cache current, Hydra is never imported (compose below imports it on a miss): 0.25 s of every start.
# One file an entry, so that two Snakemake starts of different configs at once (two test workers,
# two experiments) never write over each other's entries; the newest KEEP files are kept.
CACHE_DIR = Path(".snakemake") / "eegexp" / "workflow_cache"
KEEP = 10
_base = Path(workflow.basedir)


def _key(parts, *texts):
    h = hashlib.sha256()
    for t in texts:
        h.update(t.encode())
    for p in parts:
        h.update(p.as_posix().encode())
        h.update(p.read_bytes())
    return h.hexdigest()


TREE_KEY = _key(
    [*sorted((_base / "conf").rglob("*.yaml")), *sorted((_base / "eegexp" / "config").glob("*.py")),
     _base / "eegexp" / "artifacts" / "layout.py", _base / "eegexp" / "stages" / "__init__.py",
     Path(importlib.util.find_spec("hydra").origin)],  # Hydra's __init__, its __version__ (found, not imported)
    json.dumps(OVERRIDES),
)
CODE_KEY = f"code-{_key(sorted((_base / 'eegexp').rglob('*.py')))}"


def _load(key):
    try:
        return json.loads((CACHE_DIR / f"{key}.json").read_text())
    except (OSError, ValueError):
        return {}


_tree = _load(TREE_KEY)
_code = _load(CODE_KEY)


def compose(overrides):
    """The config tree composed by Hydra with ``overrides`` (validated), from this workflow's conf/."""
    from eegexp.config.composition import compose as hydra_compose  # Hydra's import, only where the cache has no entry

    return hydra_compose(overrides, config_dir=_base / "conf")


def _save_cache():
    CACHE_DIR.mkdir(parents=True, exist_ok=True)
    for key, entry in ((TREE_KEY, _tree), (CODE_KEY, _code)):
        tmp = CACHE_DIR / f"{key}.{os.getpid()}.tmp"
        tmp.write_text(json.dumps(entry))
        os.replace(tmp, CACHE_DIR / f"{key}.json")
    for old in sorted(CACHE_DIR.glob("*.json"), key=lambda f: f.stat().st_mtime)[:-KEEP]:
        old.unlink(missing_ok=True)


if "config" in _tree:
    CFG = OmegaConf.create(_tree["config"])
else:
    CFG = compose(OVERRIDES)  # validated: a bad override stops here
    _tree["config"] = OmegaConf.to_container(CFG, resolve=False)
    _tree.setdefault("digests", {})
    _save_cache()
DIGESTS = _tree.setdefault("digests", {})
ROOT = CFG.paths.root
L = Layout(ROOT)  # every path of the study (eegexp/artifacts/layout.py)

# the study's sessions (calib, train, test, and the sessions of other phantoms: issue 18), the ones with a
# reference annotation of their own, and the splits of the grid's data (dataset.splits)
SESSIONS = list(CFG.capture.sessions)
HEAD_SESSIONS = head_sessions(CFG)
ANNOTATED = annotated_sessions(CFG)
SPLITS = list(CFG.dataset.splits)
TEST_SPLITS = [s for s in SPLITS if s != "train"]


def split_sessions(split):
    return sorted(CFG.dataset.splits[split].sessions)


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


WILDCARD_OVERRIDES = {"session": "session", "arch": "model", "modality": "modality", "target": "target",
                      "split": "evaluate.split"}


@lru_cache(maxsize=None)
def _job_cfg(extra):
    return compose([*OVERRIDES, *extra])


def job_config(name):
    """A param for a stage's jobs: the hash of the resolved config the stage reads (STAGES[name].reads),
    composed with the job's wildcards as the job's command composes it."""

    def digest(wildcards):
        wc = dict(wildcards.items())
        extra = tuple(f"{WILDCARD_OVERRIDES[k]}={v}" for k, v in sorted(wc.items()) if k in WILDCARD_OVERRIDES)
        key = json.dumps([name, extra, sorted(wc.items())])
        if key not in DIGESTS:
            DIGESTS[key] = config_digest(_job_cfg(extra), STAGES[name].reads, **wc)
            _save_cache()
        return DIGESTS[key]

    return digest


def stage_code(name):
    """The source files a stage runs (its import closure): a change to any reruns its jobs."""
    if name not in _code:
        _code[name] = [str(p) for p in code_closure(f"eegexp.stages.{STAGES[name].module}")]
        _save_cache()
    return _code[name]


def grid_runs():
    """The runs of the grid (arch x modality x target from the config)."""
    g = CFG.grid
    return [run_name(a, m, t) for a in g.archs for m in g.modalities for t in g.targets]


def run_outputs(name):
    """A file of every run of the grid, e.g. run_outputs("metrics")."""
    return [getattr(L.run(r), name) for r in grid_runs()]


def capture_outputs(sessions=SESSIONS):
    return [L.capture(s).frames_csv for s in sessions]


def stop_rate_timers():
    """Cancel the pending non-daemon threading.Timers of this process (the Snakefile's onsuccess/onerror)."""
    for t in threading.enumerate():
        if isinstance(t, threading.Timer) and not t.daemon:
            t.cancel()


def freeze_objects():
    """Move every object this process holds now to the garbage collector's permanent generation
    (``gc.freeze``): neither a collection during the run nor the one at Python's exit passes over
    them again. Snakemake's exit spent 0.3 s in that last collection over its imports and this
    Snakefile's (a dry run 1.95 -> 1.65 s). Cyclic garbage among them is left to the OS at exit."""
    gc.freeze()
