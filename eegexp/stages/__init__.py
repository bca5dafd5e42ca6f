"""The stage apps: one thin Hydra app per DAG rule (config in, library calls, artifacts out), and
:data:`STAGES`, the one registry of them that the CLI (``eegexp <stage>``), the default output
folders (``out_dir``) and the workflow share.

These are the only modules that know Hydra; everything they call is a library that never
imports a stage (the import-linter contracts in pyproject.toml hold that).
"""

from __future__ import annotations

import dataclasses
import logging
import sys
import typing
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from omegaconf import DictConfig, OmegaConf

from ..artifacts.layout import Layout, adapt_variant
from ..config import annotated_sessions, conf_dir, groups
from ..core.errors import DISK_FULL, ConfigError, EegexpError, disk_full
from ..speedups import compose_once, freeze_at_exit

T = TypeVar("T")


@dataclass(frozen=True)
class Stage:
    module: str                                   # eegexp.stages.<module>
    help: str
    out_dir: Callable[[Layout, DictConfig], Path]  # where it writes when no out_dir is given


STAGES: dict[str, Stage] = {
    "capture": Stage(
        "capture", "Move the robot through planned poses and record RGB-D frames (paper 2.1).",
        lambda L, c: L.capture(c.session).path),
    "calibrate": Stage(
        "calibrate", "Hand-eye calibration from the checkerboard session: QR24 and OpenCV's methods (paper 2.1).",
        lambda L, c: L.calibration.path),
    "annotate": Stage(
        "annotate", "The reference annotation: the electrodes of one train frame, clicks to 3D (paper 2.2).",
        lambda L, c: L.annotations.path),
    "manual": Stage(
        "manual", "The manual labels of the test frames (paper 2.2).", lambda L, c: L.annotations.path),
    "phantom": Stage(
        "phantom", "A model of the phantom (the reference cloud or a TSDF fusion) and its electrodes from many views.",
        lambda L, c: L.phantom),
    "labels": Stage(
        "labels", "Transfer the reference annotation to every frame of a session, eq. (1)-(2) (paper 2.2).",
        lambda L, c: L.label_dir.path),
    "label_quality": Stage(
        "label_quality", "Generated labels against the manual ones (and the simulator's truth).",
        lambda L, c: L.label_dir.path),
    "dataset": Stage(
        "dataset", "Crop registered color and depth to the workspace; 2D/3D targets as memory-mapped arrays (paper 2.3).",
        lambda L, c: L.dataset(c.session).path),
    "train": Stage(
        "train", "Train one CNN of the grid {arch}-{modality}-{target}; -m sweeps the grid (paper 2.3).",
        lambda L, c: L.run(c.run_name).path),
    "adapt": Stage(
        "adapt", "A trained run carried to another domain: fine-tuned on k manually labelled frames of a session.",
        lambda L, c: L.adapt_run(c.session, c.run_name, adapt_variant(c.adapt.method.mode, c.adapt.method.k)).path),
    "evaluate": Stage(
        "evaluate", "One run on the test frames: MAE, rMAE, aCC vs generated and manual labels; latency (Table 1).",
        lambda L, c: L.run(c.run_name).path),
    "report": Stage(
        "report", "Table 1 (md, tex, csv), the calibration table and figures, from cached artifacts.",
        lambda L, c: L.report.path),
    "track": Stage(
        "track", "The study's runs in MLflow (config, per-epoch losses, Table 1's metrics, latency, files) and "
        "TensorBoard, after the report.",
        lambda L, c: L.tracking.path),
    "predict": Stage(
        "predict", "A trained model.pt on new frames (a session, PNGs or the camera): electrode positions, latency, ONNX.",
        lambda L, c: L.predict_dir),
    "export": Stage(
        "export", "Electrode positions for EEG software: BIDS electrodes.tsv, ASA .elc, MNE -dig.fif (K or head frame).",
        lambda L, c: L.export.path),
    "localize": Stage(
        "localize", "A subject's montage: a trained run on a session's frames, registered, fused, in the head frame; "
        "BIDS, .elc, .sfp, -dig.fif.",
        lambda L, c: L.localize(Path(c.localize.input).name).path),
    "annotate-ui": Stage(
        "annotate_ui", "The annotation tool: a local web page to mark the reference frame or the manual labels.",
        lambda L, c: L.annotations_of(_ui_session(L, c)).path),
}
BY_MODULE = {s.module: name for name, s in STAGES.items()}


def _ui_session(L: Layout, cfg: DictConfig) -> str:
    """The session whose annotations folder the annotation tool writes by default: the session of
    ``annotate_ui.capture_dir`` where that is this study's session with a reference annotation of its
    own (another phantom's) and the tool marks a reference; the fiducials of any session go to a folder
    named as the session's (``annotations/subject07/``); else train's (``annotations/``)."""
    ui = cfg.annotate_ui
    if not ui.capture_dir or ui.mode == "manual":
        return "train"
    folder = Path(ui.capture_dir)
    if ui.mode == "fiducials":
        return folder.name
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
    compose_once(sys.argv[1:], Path(CONF_PATH))
    try:
        app()
    finally:
        freeze_at_exit()  # the process ends here


def settings(cls: type[T], node: DictConfig) -> T:
    """A section of the composed config as the settings dataclass that declares it (the algorithm's own):
    its fields, nested settings made alike; keys of the section the dataclass lacks (the paths the stage
    reads, such as ``calibration.capture_dir``) stay with the stage."""
    return _settings(cls, OmegaConf.to_container(node, resolve=True))


def _settings(cls: type[T], values: dict) -> T:
    hints = typing.get_type_hints(cls)
    kw = {}
    for f in dataclasses.fields(cls):
        if f.name in values:
            v, tp = values[f.name], hints[f.name]
            if dataclasses.is_dataclass(tp) and isinstance(v, dict):
                v = _settings(tp, v)
            elif typing.get_origin(tp) is dict and dataclasses.is_dataclass(typing.get_args(tp)[1]):
                v = {k: _settings(typing.get_args(tp)[1], x) for k, x in v.items()}  # capture.sessions, ...
            kw[f.name] = v
    return cls(**kw)


def _remove_stale_temporaries(name: str, cfg: DictConfig) -> None:
    """What a killed run of this stage left half-written in its folder goes before it runs again."""
    from ..artifacts import remove_stale_temporaries

    out = cfg.get("out_dir")
    if out and Path(out).is_dir():
        removed = remove_stale_temporaries(out)
        if removed:
            logging.getLogger(f"eegexp.{name}").warning(
                "removed %d temporary file(s) a killed run left under %s (e.g. %s)", len(removed), out, removed[0].name)


def run_stage(name: str, fn: Callable[..., Any], cfg: DictConfig, **kwargs: Any) -> Any:
    """Validate ``cfg`` and run ``fn(cfg, **kwargs)``; a project error becomes one line and exit 1,
    Ctrl-C exit 130 (after the stage has saved what it had)."""
    from ..config.validation import validate  # (see run_app)

    try:
        validate(cfg)
        _remove_stale_temporaries(name, cfg)
        return fn(cfg, **kwargs)
    except EegexpError as e:
        logging.getLogger(f"eegexp.{name}").debug("error", exc_info=True)
        print(f"eegexp {name}: error: {e}", file=sys.stderr)
        sys.exit(1)
    except OSError as e:
        if e.errno not in DISK_FULL:  # a full disk outside the atomic writes (a journal, a log): one line too
            raise
        where = Path(e.filename) if e.filename else Path.cwd()
        print(f"eegexp {name}: error: {disk_full(where.parent, where.name)}", file=sys.stderr)
        sys.exit(1)
    except KeyboardInterrupt:
        print(f"eegexp {name}: interrupted; rerun the same command to resume", file=sys.stderr)
        sys.exit(130)
