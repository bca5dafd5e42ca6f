"""Project error types. The CLI turns any of them into one line and exit status 1."""

import errno
import shutil
from pathlib import Path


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


DISK_FULL = (errno.ENOSPC, errno.EDQUOT)


def disk_full(folder: Path, name: str, needed: int | None = None) -> ArtifactError:
    """The one line for a write that found no space: the folder, the file, what it needed and what is free."""
    try:
        free = f"{shutil.disk_usage(folder).free / 1e6:.1f} MB free"
    except OSError:
        free = "free space unknown"
    need = f"{needed / 1e6:.1f} MB needed, " if needed is not None else ""
    return ArtifactError(f"{folder}: no space left on the device for {name} ({need}{free}); free some space and "
                         "run the same command again (what is written is kept)")
