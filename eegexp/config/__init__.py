"""The configuration: the schema of conf/ (:mod:`.schema`), its validation (:mod:`.validation`)
and composition outside a Hydra app (:mod:`.composition`)."""

from .composition import compose, conf_dir, group_option, overrides_from_mapping
from .validation import validate

__all__ = ["compose", "conf_dir", "group_option", "overrides_from_mapping", "validate"]
