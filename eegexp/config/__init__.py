"""The configuration: the schema of conf/ (:mod:`.schema`), its validation (:mod:`.validation`),
its composition outside a Hydra app (:mod:`.composition`), and what reads a composed tree without
Hydra (:mod:`.tree`).

The names of :mod:`.tree` are imported here at once; the others, which import Hydra, when first
used: a Snakemake start whose cache holds the composed tree never imports Hydra (0.25 s).
"""

from importlib import import_module

from .tree import annotated_sessions, conf_dir, groups, head_sessions, overrides_from_mapping, phantom_of, reference_session, uses_phantom

_WITH_HYDRA = {"compose": "composition", "group_option": "composition", "check_overrides": "validation",
               "validate": "validation"}

__all__ = ["annotated_sessions", "check_overrides", "compose", "conf_dir", "group_option", "groups", "head_sessions",
           "overrides_from_mapping", "phantom_of", "reference_session", "uses_phantom", "validate"]


def __getattr__(name: str):
    if name in _WITH_HYDRA:
        return getattr(import_module(f".{_WITH_HYDRA[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
