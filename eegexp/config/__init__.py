"""The configuration: the schema of conf/ (:mod:`.schema`), its validation (:mod:`.validation`)
and composition outside a Hydra app (:mod:`.composition`)."""

from .composition import compose, conf_dir, group_option, groups, overrides_from_mapping
from .schema import uses_phantom
from .validation import annotated_sessions, check_overrides, head_sessions, phantom_of, reference_session, validate

__all__ = ["annotated_sessions", "check_overrides", "compose", "conf_dir", "group_option", "groups", "head_sessions",
           "overrides_from_mapping", "phantom_of", "reference_session", "uses_phantom", "validate"]
