"""Composing the config tree outside a Hydra app (Snakemake, tests), and one option of a config
group as written. What needs no Hydra (``conf/``'s place, the ``layout`` resolver, ``--config`` as
overrides, the sessions) is in :mod:`.tree`."""

from __future__ import annotations

import copy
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


def is_value_override(override: str, groups: set[str]) -> bool:
    """Whether a command-line override only sets a value (``session=test``, ``adapt.method.k=null``): no
    config group chosen, nothing added or deleted, nothing of Hydra's own. Composing with it is composing
    without it and then setting the value, which is what Hydra itself does last."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    o = OverridesParser.create().parse_override(override)
    return not (o.is_add() or o.is_force_add() or o.is_delete() or o.is_hydra_override() or o.package is not None
                or o.key_or_group in groups)


def with_values(cfg: DictConfig, overrides: list[str], config_groups: set[str]) -> DictConfig:
    """A copy of the composed tree ``cfg`` with the value overrides ``overrides`` (:func:`is_value_override`)
    set as Hydra sets them after composing (its parser, its setter), validated: the tree that composing
    with them gives, without a second composition (0.35 s each, a hundred in a large study's DAG).
    ``config_groups``: the tree's groups (:func:`~eegexp.config.tree.groups`), for the overrides' check."""
    from hydra._internal.config_loader_impl import ConfigLoaderImpl
    from hydra.core.override_parser.overrides_parser import OverridesParser

    check_overrides(list(overrides), config_groups)
    out = copy.deepcopy(cfg)
    ConfigLoaderImpl._apply_overrides_to_config(OverridesParser.create().parse_overrides(list(overrides)), out)
    return validate(out)


def group_option(group: str, name: str) -> DictConfig:
    """One option of a config group as written in conf/ (e.g. ``model/densenet121.yaml``)."""
    path = conf_dir() / group / f"{name}.yaml"
    if not path.is_file():
        raise ConfigError(f"{group}: no option {name!r} ({path} does not exist)")
    return OmegaConf.load(path)
