"""The configuration: the schema of conf/ (:mod:`.schema`), its validation (:mod:`.validation`)
and composition outside a Hydra app (:mod:`.composition`)."""

from .composition import compose, conf_dir, group_option, groups, overrides_from_mapping
from .schema import uses_phantom
from .validation import check_overrides, validate

__all__ = ["check_overrides", "compose", "conf_dir", "group_option", "groups", "overrides_from_mapping", "uses_phantom",
           "validate"]
