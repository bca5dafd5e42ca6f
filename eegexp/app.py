"""The thin layer between Hydra and a stage's plain function: validation and one-line errors."""

from __future__ import annotations

import logging
import sys
from typing import Any, Callable

from omegaconf import DictConfig

from .config import CONF_DIR, validate
from .errors import EegexpError

# absolute: the stage apps find conf/ whether run as `python -m eegexp.<stage>` or `eegexp <stage>`
CONF_PATH = str(CONF_DIR)


def run_stage(name: str, fn: Callable[..., Any], cfg: DictConfig, **kwargs: Any) -> Any:
    """Validate ``cfg`` and run ``fn(cfg, **kwargs)``; a project error becomes one line and exit 1,
    Ctrl-C exit 130 (after the stage has saved what it had)."""
    try:
        validate(cfg)
        return fn(cfg, **kwargs)
    except EegexpError as e:
        logging.getLogger(f"eegexp.{name}").debug("error", exc_info=True)
        print(f"eegexp {name}: error: {e}", file=sys.stderr)
        sys.exit(1)
    except KeyboardInterrupt:
        print(f"eegexp {name}: interrupted; rerun the same command to resume", file=sys.stderr)
        sys.exit(130)
