"""What reads a composed tree without composing one, and imports no Hydra: where ``conf/`` is, its
config groups, Snakemake's ``--config`` as Hydra overrides, the ``layout`` resolver that gives conf/
its default paths, and the study's sessions.

The workflow's start reads only this when its cache holds the composed tree (``workflow/rules/
common.smk``): importing Hydra and the schema it registers would add a quarter of a second to every
``snakemake`` call, a report rebuild or a dry run.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from ..artifacts.layout import Layout
from ..core.errors import ConfigError

CONF_ENV = "EEGEXP_CONF"


def conf_dir() -> Path:
    """The config tree: ``$EEGEXP_CONF``, else ``conf/`` of the source checkout the package runs
    from, else ``./conf``."""
    candidates = [Path(os.environ[CONF_ENV])] if os.environ.get(CONF_ENV) else []
    candidates += [Path(__file__).resolve().parents[2] / "conf", Path.cwd() / "conf"]
    for c in candidates:
        if (c / "config.yaml").is_file():
            return c.resolve()
    raise ConfigError(f"conf/: no config tree found (looked in {', '.join(map(str, candidates))}); run from the "
                      f"eegexp checkout or set {CONF_ENV}=/path/to/eegexp/conf")


def groups(config_dir: str | Path | None = None) -> set[str]:
    """The config groups of the tree: its folders (``model``, ``hydra/launcher``, ...)."""
    root = Path(config_dir or conf_dir())
    return {p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_dir()}


def layout_path(name: str, *args: Any, _root_: DictConfig) -> str:
    """``${layout:NAME[,ARG]}`` in conf/: the path ``Layout(paths.root).NAME(ARG)`` (or the property)."""
    try:
        attr = getattr(Layout(Path(_root_.paths.root)), name)
    except AttributeError:
        raise ConfigError(f"${{layout:{name}}}: Layout has no path {name!r}") from None
    value = attr(*(str(a) for a in args)) if callable(attr) else attr
    return str(getattr(value, "path", value))  # a folder class (CaptureDir, ...) or a Path


if not OmegaConf.has_resolver("layout"):
    OmegaConf.register_new_resolver("layout", layout_path)


def _override_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if v is None:
        return "null"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, (list, tuple)):
        return "[" + ",".join(_override_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ",".join(f"{k}:{_override_value(x)}" for k, x in v.items()) + "}"
    s = str(v)
    # Hydra's grammar treats these characters specially; quote such strings
    if any(c in s for c in " ,=[]{}()'\"\\:%@$") or s == "":
        return "'" + s.replace("\\", "\\\\").replace("'", "\\'") + "'"
    return s


def overrides_from_mapping(mapping: dict, prefix: str = "") -> list[str]:
    """Hydra override strings from a nested mapping (Snakemake's ``--config``).

    ``{"experiment": "paper", "paths": {"results": "/data"}}`` gives
    ``["experiment=paper", "paths.results=/data"]``: nested dicts become dotted keys, so
    ``snakemake --config experiment=paper paths='{results: /data}'`` reaches every stage.
    """
    out: list[str] = []
    for k, v in mapping.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and v and key.split(".")[0] != "hydra":
            out.extend(overrides_from_mapping(v, key + "."))
        else:
            out.append(f"{key}={_override_value(v)}")
    return out


def head_sessions(cfg: DictConfig) -> list[str]:
    """The sessions that film the head: every session but calib, in the config's order."""
    return [s for s in cfg.capture.sessions if s != "calib"]


def reference_session(cfg: DictConfig, session: str) -> str:
    """The session whose reference annotation labels ``session``: its ``reference_session``, by default
    train's (the paper: one annotation for the train and test sessions)."""
    return cfg.capture.sessions[session].reference_session or "train"


def annotated_sessions(cfg: DictConfig) -> list[str]:
    """The sessions with a reference annotation of their own (train always)."""
    return list(dict.fromkeys(reference_session(cfg, s) for s in ["train", *head_sessions(cfg)]))


def phantom_of(cfg: DictConfig, session: str) -> str:
    """The name of the phantom a session films (``-`` for the rig's own, where it names none)."""
    return cfg.capture.sessions[session].phantom or "-"


def uses_phantom(labels_cfg) -> bool:
    """Whether the labels need the phantom stage's model: a refinement, or electrodes from many views."""
    return labels_cfg.refine.method != "none" or labels_cfg.electrodes == "views"


def target_names(cfg: DictConfig) -> list[str]:
    """What the labels and the networks hold per frame: the cap's electrodes, then the fiducials where
    ``labels.fiducials`` (eegexp.core.data.FIDUCIALS)."""
    from ..core.data import FIDUCIALS

    return [*cfg.eeg_cap.electrodes, *(FIDUCIALS if cfg.labels.fiducials else ())]
