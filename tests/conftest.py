"""Fixtures shared by the unit, integration and e2e tests; plain helpers are in tests/helpers/."""

import os

import numpy as np
import pytest

from tests.helpers import browser_unavailable, launch_chromium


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


@pytest.fixture
def env():
    e = dict(os.environ)
    e.pop("HYDRA_FULL_ERROR", None)
    return e


@pytest.fixture(scope="session")
def study(tmp_path_factory):
    """The one small simulated study the integration tests share: every stage up to the datasets
    (calib 14 frames, train 12, test 5; inputs at a quarter of the crop). Returns (root, overrides)."""
    from eegexp.artifacts.layout import Layout
    from eegexp.config import compose
    from eegexp.stages.annotate import annotate
    from eegexp.stages.calibrate import calibrate
    from eegexp.stages.capture import capture
    from eegexp.stages.dataset import dataset
    from eegexp.stages.label_quality import label_quality
    from eegexp.stages.labels import labels
    from eegexp.stages.manual import manual

    results = tmp_path_factory.mktemp("study")
    base = [f"paths.results={results}", "capture.sessions.train.n_frames=12", "capture.sessions.test.n_frames=5",
            "dataset.scale=0.25"]
    L = Layout(results / "tiny")
    for s in ("calib", "train", "test"):
        capture(compose(base + [f"session={s}", f"out_dir={L.capture(s).path}"]), progress=False)
    calibrate(compose(base + [f"out_dir={L.calibration.path}"]), progress=False)
    annotate(compose(base + [f"out_dir={L.annotations.path}"]), progress=False)
    manual(compose(base + [f"out_dir={L.annotations.path}"]), progress=False)
    for s in ("train", "test"):
        labels(compose(base + [f"session={s}", f"out_dir={L.label_dir.path}"]), progress=False)
    label_quality(compose(base + [f"out_dir={L.label_dir.path}"]), progress=False)
    for s in ("train", "test"):
        dataset(compose(base + [f"session={s}", f"out_dir={L.dataset(s).path}"]), progress=False)
    return L.root, base


@pytest.fixture(scope="session")
def browser():
    """A real headless Chromium (the system's, driven by Playwright). ``make test`` installs Debian's
    chromium (scripts/system-deps.sh browser); elsewhere the test is skipped with the reason."""
    why = browser_unavailable()
    if why:
        pytest.skip(why)
    with launch_chromium() as b:
        yield b
