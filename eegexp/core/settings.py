"""A setting declared once: a field of a section's settings dataclass, with its default and its checks.

The algorithm that uses a section declares its dataclass (``labels.registration.RefineSettings``, ...);
the schema of conf/ takes that same dataclass as the section, so Hydra fills it, the config's validation
checks each field's ``gt``/``ge``/``lt``/``le``/``len``/``minlen``/``choices``, and the stage app hands the
algorithm an instance of it.
"""

from __future__ import annotations

from dataclasses import field
from typing import Any


def setting(default: Any, **checks: Any) -> Any:
    """A dataclass field with ``default`` and the checks that the config's validation applies."""
    if isinstance(default, list):
        return field(default_factory=lambda d=default: list(d), metadata=checks)
    return field(default=default, metadata=checks)
