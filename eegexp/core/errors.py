"""Project error types. The CLI turns any of them into one line and exit status 1."""


class EegexpError(Exception):
    """Base class: the message names the file, key, frame or value at fault."""


class ConfigError(EegexpError):
    """A configuration value is out of range or inconsistent (message names the key)."""


class PlanError(EegexpError):
    """A planned robot pose leaves the safety envelope (message names the pose)."""


class ArtifactError(EegexpError):
    """An artifact on disk is missing, malformed or inconsistent (message names the file)."""


class GeometryError(EegexpError):
    """Invalid geometric input (non-finite, wrong shape, not a rigid transform)."""
