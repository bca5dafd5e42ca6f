"""Composing the config tree outside a Hydra app (Snakemake, tests), finding ``conf/``, the
``layout`` resolver that gives conf/ its default paths, and Snakemake's ``--config`` as Hydra
overrides."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from hydra import compose as hydra_compose
from hydra import initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from omegaconf import DictConfig, OmegaConf

from ..artifacts.layout import Layout
from ..errors import ConfigError
from . import schema  # noqa: F401  (registers the schema with Hydra's ConfigStore)
from .validation import check_overrides, validate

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


def groups(config_dir: str | Path | None = None) -> set[str]:
    """The config groups of the tree: its folders (``model``, ``hydra/launcher``, ...)."""
    root = Path(config_dir or conf_dir())
    return {p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_dir()}


def compose(overrides: list[str] | None = None, config_dir: str | Path | None = None) -> DictConfig:
    """Compose the config tree like a stage app would (for Snakemake and tests); validated."""
    check_overrides(list(overrides or []), groups(config_dir))
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(Path(config_dir or conf_dir()).resolve()), version_base="1.3"):
        cfg = hydra_compose(config_name="config", overrides=list(overrides or []))
    return validate(cfg)


def group_option(group: str, name: str) -> DictConfig:
    """One option of a config group as written in conf/ (e.g. ``model/densenet121.yaml``)."""
    path = conf_dir() / group / f"{name}.yaml"
    if not path.is_file():
        raise ConfigError(f"{group}: no option {name!r} ({path} does not exist)")
    return OmegaConf.load(path)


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
