import os
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
PYTHON = sys.executable


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def compose_cfg():
    """Compose the real config tree with overrides (validated), like a stage app does."""
    from eegexp.config import compose

    def _compose(*overrides: str):
        return compose(list(overrides))

    return _compose


def small_capture_overrides(out_dir, session="test", n=3):
    """Overrides for a quick capture of one session into ``out_dir``."""
    return [f"session={session}", f"out_dir={out_dir}", f"capture.sessions.{session}.n_frames={n}"]


@pytest.fixture
def env():
    e = dict(os.environ)
    e.pop("HYDRA_FULL_ERROR", None)
    return e
