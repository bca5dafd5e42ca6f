"""Composing the config tree outside a Hydra app (Snakemake, tests), and one option of a config
group as written. What needs no Hydra (``conf/``'s place, the ``layout`` resolver, ``--config`` as
overrides, the sessions) is in :mod:`.tree`."""

from __future__ import annotations

from pathlib import Path

from hydra import compose as hydra_compose
from hydra import initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from omegaconf import DictConfig, OmegaConf

from ..core.errors import ConfigError
from . import schema  # noqa: F401  (registers the schema with Hydra's ConfigStore)
from .tree import conf_dir, groups
from .validation import check_overrides, validate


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
