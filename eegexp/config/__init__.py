"""The configuration: the schema of conf/ (:mod:`.schema`), its validation (:mod:`.validation`),
its composition outside a Hydra app (:mod:`.composition`), and what reads a composed tree without
Hydra (:mod:`.tree`, whose names are imported here).

Importing this package imports no Hydra: a Snakemake start whose cache holds the composed tree
never does (0.25 s). Import ``compose`` and ``validate`` from their modules, which do; a module
named in an import is also what the workflow's code closures see (``eegexp.stages.code_closure``).
"""

from .tree import (
                   annotated_sessions,
                   conf_dir,
                   groups,
                   head_sessions,
                   overrides_from_mapping,
                   phantom_of,
                   reference_session,
                   target_names,
                   uses_phantom,
)

__all__ = ["annotated_sessions", "conf_dir", "groups", "head_sessions", "overrides_from_mapping", "phantom_of",
           "reference_session", "target_names", "uses_phantom"]
