"""The stage apps: one thin Hydra app per DAG rule (config in, library calls, artifacts out), and
:data:`STAGES`, the one registry of them that the CLI (``eegexp <stage>``), the default output
folders (``out_dir``) and the workflow share.

These are the only modules that know Hydra; everything they call is a library that never
imports a stage (the import-linter contracts in pyproject.toml hold that).
"""

from __future__ import annotations

import ast
import fnmatch
import functools
import gc
import hashlib
import json
import logging
import re
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from ..artifacts.layout import Layout
from ..config import annotated_sessions, conf_dir, groups
from ..errors import ConfigError, EegexpError


@dataclass(frozen=True)
class Stage:
    module: str                                   # eegexp.stages.<module>; python -m eegexp.<module>
    help: str
    out_dir: Callable[[Layout, DictConfig], Path]  # where it writes when no out_dir is given
    reads: tuple[str, ...] = ()                   # the config it uses ({session}: the job's): a change reruns it


STAGES: dict[str, Stage] = {
    "capture": Stage(
        "capture", "Move the robot through planned poses and record RGB-D frames (paper 2.1).",
        lambda L, c: L.capture(c.session).path,
        reads=("seed", "rig", "eeg_cap", "calibration.checkerboard", "capture.sessions.{session}", "capture.workspace",
               "capture.mode", "capture.continuous", "capture.order", "capture.png_compression", "capture.plan_file")),
    "calibrate": Stage(
        "calibrate", "Hand-eye calibration from the checkerboard session: QR24 and OpenCV's methods (paper 2.1).",
        lambda L, c: L.calibration.path, reads=("seed", "calibration")),
    "annotate": Stage(
        "annotate", "The reference annotation: the electrodes of one train frame, clicks to 3D (paper 2.2).",
        lambda L, c: L.annotations.path,
        reads=("seed", "eeg_cap", "labels.reference_frame", "labels.reference_mode", "labels.depth_search_px",
               "labels.annotation_noise_px")),
    "manual": Stage(
        "manual", "The manual labels of the test frames (paper 2.2).", lambda L, c: L.annotations.path,
        reads=("seed", "eeg_cap", "labels.depth_search_px", "labels.manual_noise_px", "labels.manual_min_cos")),
    "phantom": Stage(
        "phantom", "A model of the phantom (the reference cloud or a TSDF fusion) and its electrodes from many views.",
        lambda L, c: L.phantom,
        reads=("eeg_cap", "capture.workspace", "labels.refine", "labels.fused", "labels.electrodes", "labels.views")),
    "labels": Stage(
        "labels", "Transfer the reference annotation to every frame of a session, eq. (1)-(2) (paper 2.2).",
        lambda L, c: L.label_dir.path,
        reads=("labels.visible_max_distance_mm", "labels.search_radius_px", "labels.refine", "labels.electrodes",
               "labels.pixel")),
    "label_quality": Stage(
        "label_quality", "Generated labels against the manual ones (and the simulator's truth).",
        lambda L, c: L.label_dir.path,
        reads=("eeg_cap", "labels.visible_max_distance_mm", "labels.search_radius_px", "labels.refine.method",
               "labels.electrodes", "labels.pixel")),
    "dataset": Stage(
        "dataset", "Crop registered color and depth to the workspace; 2D/3D targets as memory-mapped arrays (paper 2.3).",
        lambda L, c: L.dataset(c.session).path, reads=("eeg_cap", "dataset.margin_px", "dataset.scale")),
    "train": Stage(
        "train", "Train one CNN of the grid {arch}-{modality}-{target}; -m sweeps the grid (paper 2.3).",
        lambda L, c: L.run(c.run_name).path, reads=("model", "modality", "target", "train", "weights_dir")),
    "evaluate": Stage(
        "evaluate", "One run on the test frames: MAE, rMAE, aCC vs generated and manual labels; latency (Table 1).",
        lambda L, c: L.run(c.run_name).path,
        reads=("model", "evaluate.latency_runs", "evaluate.runtimes", "evaluate.calibration_frames", "train.device")),
    "report": Stage(
        "report", "Table 1 (md, tex, csv), the calibration table and figures, from cached artifacts.",
        lambda L, c: L.report.path, reads=("experiment_name", "grid", "report.allow_missing")),
    "predict": Stage(
        "predict", "A trained model.pt on new frames (a session, PNGs or the camera): electrode positions, latency, ONNX.",
        lambda L, c: L.predict_dir),
    "export": Stage(
        "export", "Electrode positions for EEG software: BIDS electrodes.tsv, ASA .elc, MNE -dig.fif (K or head frame).",
        lambda L, c: L.export.path),
    "annotate-ui": Stage(
        "annotate_ui", "The annotation tool: a local web page to mark the reference frame or the manual labels.",
        lambda L, c: L.annotations_of(_ui_session(L, c)).path),
}
BY_MODULE = {s.module: name for name, s in STAGES.items()}
PACKAGE_DIR = Path(__file__).resolve().parent.parent


def _module_file(module: str) -> Path | None:
    """The source file of an ``eegexp.*`` module (a package's ``__init__.py``), None if there is none."""
    parts = module.split(".")[1:]
    if not parts:
        return PACKAGE_DIR / "__init__.py"
    rel = Path(*parts)
    for p in (PACKAGE_DIR / rel.with_suffix(".py"), PACKAGE_DIR / rel / "__init__.py"):
        if p.is_file():
            return p
    return None


def _imports(module: str, path: Path) -> set[str]:
    """The ``eegexp.*`` modules a source file imports (at any depth in the file). Each file is parsed
    once per process and version of it (the workflow asks for every stage's closure at start)."""
    st = path.stat()
    return set(_imports_of(module, str(path), st.st_mtime_ns, st.st_size))


@functools.cache
def _imports_of(module: str, path_: str, mtime_ns: int, size: int) -> frozenset[str]:
    path = Path(path_)
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.split(".")[0] == "eegexp")
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(parts + ([base] if base else []))
            if base.split(".")[0] != "eegexp":
                continue
            found.add(base)
            found.update(f"{base}.{a.name}" for a in node.names)  # `from pkg import submodule`
    return frozenset(found)


# keys added after studies were run, whose default means "as before" (issue 18's phantoms, the
# fusion's grazing-angle filter of session 10): at that default they are left out of the digests,
# so adding them reran nothing
AS_BEFORE = {"capture.sessions.*.phantom": None, "capture.sessions.*.reference_session": None,
             "rig.sim.phantoms": {}, "dataset.split": None,
             "dataset.splits": {"train": {"sessions": ["train"], "unseen": False},
                                "test": {"sessions": ["test"], "unseen": False}},
             "evaluate.split": "test", "labels.fused.min_cos": 0.0}


def as_before(key: str, value: Any) -> Any:
    """``value`` (the resolved config at ``key``) without the keys of :data:`AS_BEFORE` at their defaults."""
    if isinstance(value, dict):
        return {k: as_before(f"{key}.{k}", v) for k, v in value.items()
                if not any(fnmatch.fnmatchcase(f"{key}.{k}", pat) and v == d for pat, d in AS_BEFORE.items())}
    return value


def config_digest(cfg: DictConfig, keys: tuple[str, ...], **fmt: str) -> str:
    """A hash of the resolved values of config ``keys`` (``{session}`` etc. filled from ``fmt``): equal
    for every spelling of one config (defaults spelled out, overrides reordered), different when a
    value a stage uses changes."""
    parts = {}
    for k in keys:
        key = k.format(**fmt)
        node = OmegaConf.select(cfg, key, throw_on_missing=True)
        parts[key] = as_before(key, OmegaConf.to_container(node, resolve=True)) if OmegaConf.is_config(node) else node
    return hashlib.sha256(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()[:16]


def code_closure(module: str) -> list[Path]:
    """The source files a module runs: its import closure inside eegexp, parent packages included.
    A change to any of them can change what the module computes."""
    seen: dict[str, Path] = {}
    todo = [module]
    while todo:
        m = todo.pop()
        if m in seen:
            continue
        parts = m.split(".")
        todo += [".".join(parts[:i]) for i in range(1, len(parts))]  # importing a.b.c runs a and a.b
        path = _module_file(m)
        if path is None:
            continue  # a name imported from a module, not a module itself
        seen[m] = path
        todo += sorted(_imports(m, path) - seen.keys())
    return sorted(set(seen.values()))


def _ui_session(L: Layout, cfg: DictConfig) -> str:
    """The session whose annotations folder the annotation tool writes by default: the session of
    ``annotate_ui.capture_dir`` where that is this study's session with a reference annotation of its
    own (another phantom's, issue 18) and the tool marks a reference; else train's (``annotations/``)."""
    ui = cfg.annotate_ui
    if not ui.capture_dir or ui.mode == "manual":
        return "train"
    folder = Path(ui.capture_dir)
    own = folder.name in annotated_sessions(cfg) and L.capture(folder.name).path.resolve() == folder.resolve()
    return folder.name if own else "train"


def default_out_dir(job: str, *, _root_: DictConfig) -> str:
    """``out_dir``'s default (conf/config.yaml): the folder of the stage named by Hydra's job name."""
    if job not in BY_MODULE:
        raise ConfigError(f"out_dir: no default for {job!r}; pass out_dir=...")
    return str(STAGES[BY_MODULE[job]].out_dir(Layout(Path(_root_.paths.root)), _root_))


if not OmegaConf.has_resolver("eegexp_out_dir"):
    OmegaConf.register_new_resolver("eegexp_out_dir", default_out_dir)


def _conf_path() -> str:
    try:
        return str(conf_dir())
    except ConfigError as e:
        print(f"eegexp: error: {e}", file=sys.stderr)
        sys.exit(2)


# absolute: the stage apps find conf/ whether run as `python -m eegexp.<stage>` or `eegexp <stage>`
CONF_PATH = _conf_path()


_HYDRA_MODE_KEY = re.compile(r"^[+~]*hydra\.(mode|searchpath)\b")
_PACKAGE = re.compile(r"(?m)^#\s*@package\s+(\S+)")


def may_set_hydra_mode(argv: list[str], conf: Path) -> bool:
    """Whether a command line or a file of the config tree ``conf`` might set Hydra's ``hydra.mode``
    (or its search path, which might bring a file that does): an override of it, or a file that
    holds it at its package (``@package`` header, else its folder: ``hydra/`` is Hydra's, the
    primary config and ``_global_`` hold a ``hydra:`` block). eegexp's tree sets it nowhere: the
    mode is -m/--multirun's."""
    import yaml

    if any(_HYDRA_MODE_KEY.match(a) for a in argv):
        return True
    loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
    for f in sorted(conf.rglob("*.yaml")):
        text = f.read_text()
        if "mode" not in text and "searchpath" not in text:
            continue
        header = _PACKAGE.search(text)
        folder = ".".join(f.parent.relative_to(conf).parts)  # the default package: the file's group
        package = folder if not header or header[1] == "_group_" else header[1].removeprefix("_global_").lstrip(".")
        if package not in ("", "hydra"):
            continue  # another package (hydra.launcher, model, ...): no hydra.mode there
        node = yaml.load(text, Loader=loader)
        if package == "" and isinstance(node, dict):
            node = node.get("hydra")
        if isinstance(node, dict) and ({"mode", "searchpath"} & node.keys()):
            return True
    return False


def compose_once(argv: list[str]) -> None:
    """Make Hydra's app start compose the config once, not twice. Before the composition for the run,
    Hydra composes the whole tree once more only to read ``hydra.mode`` (``Hydra.get_mode``; 0.25 s
    of every stage job, a quarter of a report's Python work). Where nothing can set it
    (:func:`may_set_hydra_mode`), that composition's answer is None, its default, and Hydra takes the
    mode from -m/--multirun: the answer is given without composing. Where something might set it,
    or a Hydra without that step runs, Hydra composes as always."""
    from hydra._internal.hydra import Hydra

    if callable(getattr(Hydra, "get_mode", None)) and not may_set_hydra_mode(argv, Path(CONF_PATH)):
        Hydra.get_mode = lambda self, config_name, overrides: None


def run_app(name: str, app: Callable[[], None]) -> None:
    """A stage app's entry point: the command line's override keys checked against the schema first
    (a mistyped key is one line naming the nearest valid one, where Hydra would print a paragraph),
    then the Hydra app."""
    # imported here, not at the top: the workflow imports this package and, with its cache current,
    # no Hydra; validation imports the schema, which registers eegexp_schema (conf/config.yaml's first default)
    from ..config.validation import check_overrides

    try:
        check_overrides(sys.argv[1:], groups())
    except ConfigError as e:
        print(f"eegexp {name}: error: {e}", file=sys.stderr)
        sys.exit(1)
    compose_once(sys.argv[1:])
    try:
        app()
    finally:
        # the process ends here. Python's exit would collect its cyclic garbage, passes over every object
        # the imports made (torch, timm, pandas, pandera): 1.3 s of a training job's end, 0.3 s of a
        # report's. Frozen (gc.freeze), the objects are left to the OS; atexit handlers, logging's flush
        # and the finalizers of weakref.finalize (temporary folders) still run.
        gc.freeze()


def run_stage(name: str, fn: Callable[..., Any], cfg: DictConfig, **kwargs: Any) -> Any:
    """Validate ``cfg`` and run ``fn(cfg, **kwargs)``; a project error becomes one line and exit 1,
    Ctrl-C exit 130 (after the stage has saved what it had)."""
    from ..config.validation import validate  # (see run_app)

    try:
        validate(cfg)
        return fn(cfg, **kwargs)
    except EegexpError as e:
        logging.getLogger(f"eegexp.{name}").debug("error", exc_info=True)
        print(f"eegexp {name}: error: {e}", file=sys.stderr)
        sys.exit(1)
    except KeyboardInterrupt:
        print(f"eegexp {name}: interrupted; rerun the same command to resume", file=sys.stderr)
        sys.exit(130)
