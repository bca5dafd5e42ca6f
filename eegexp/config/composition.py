"""Composing the config tree outside a Hydra app (Snakemake, tests). What needs no Hydra (``conf/``'s
place, the ``layout`` resolver, ``--config`` as overrides, the sessions) is in :mod:`.tree`."""

from __future__ import annotations

import copy
from pathlib import Path

from hydra import compose as hydra_compose
from hydra import initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from omegaconf import DictConfig

from . import schema  # noqa: F401  (registers the schema with Hydra's ConfigStore)
from .tree import conf_dir, groups
from .validation import check_overrides, validate

# the trees Hydra composed in this process: (conf/, the state of its files, the overrides that choose
# config groups or are more than a value) -> the tree, not yet validated (its values may be set after)
_COMPOSED: dict[tuple, DictConfig] = {}


def compose(overrides: list[str] | None = None, config_dir: str | Path | None = None) -> DictConfig:
    """Compose the config tree like a stage app would (for Snakemake and tests); validated. Hydra
    composes the tree of the overrides that choose its config groups once a process (while conf/'s
    files stay as they were: 0.5-0.7 s each time); the value overrides are set on a copy of it, as Hydra
    sets them after composing (:func:`with_values`), so other values give no second composition."""
    overrides = list(overrides or [])
    conf = Path(config_dir or conf_dir()).resolve()
    config_groups = groups(conf)
    check_overrides(overrides, config_groups)
    is_value = [is_value_override(o, config_groups) for o in overrides]
    chosen = tuple(o for o, v in zip(overrides, is_value, strict=True) if not v)
    key = (str(conf), _files_state(conf), chosen)
    if key not in _COMPOSED:
        GlobalHydra.instance().clear()
        with initialize_config_dir(config_dir=str(conf), version_base="1.3"):
            _COMPOSED[key] = hydra_compose(config_name="config", overrides=list(chosen))
    return with_values(_COMPOSED[key], [o for o, v in zip(overrides, is_value, strict=True) if v], config_groups)


def _files_state(conf: Path) -> tuple:
    """The YAML files of the tree, each with its modification time and size."""
    return tuple(sorted((str(p), st.st_mtime_ns, st.st_size) for p in conf.rglob("*.yaml") for st in [p.stat()]))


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
