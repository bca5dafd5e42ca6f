import contextlib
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


@pytest.fixture(scope="session")
def pipeline(tmp_path_factory):
    """A small simulated study through calibration, annotation, labels and their quality."""
    from eegexp.annotate import annotate
    from eegexp.calibrate import calibrate
    from eegexp.capture import capture
    from eegexp.config import compose
    from eegexp.label_quality import label_quality
    from eegexp.labels import labels
    from eegexp.manual import manual

    root = tmp_path_factory.mktemp("study")
    base = [f"paths.results={root}", "capture.sessions.train.n_frames=6", "capture.sessions.test.n_frames=5"]
    r = root / "tiny"
    for s in ("calib", "train", "test"):
        capture(compose(base + [f"session={s}", f"out_dir={r / 'capture' / s}"]), progress=False)
    calibrate(compose(base + [f"out_dir={r / 'calibration'}"]), progress=False)
    annotate(compose(base + [f"out_dir={r / 'annotations'}"]), progress=False)
    manual(compose(base + [f"out_dir={r / 'annotations'}"]), progress=False)
    for s in ("train", "test"):
        labels(compose(base + [f"session={s}", f"out_dir={r / 'labels'}"]), progress=False)
    label_quality(compose(base + [f"out_dir={r / 'labels'}"]), progress=False)
    return r, base


CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync"]


def chromium_path() -> str | None:
    import shutil

    return os.environ.get("EEGEXP_CHROMIUM") or shutil.which("chromium") or shutil.which("chromium-browser")


def browser_unavailable() -> str | None:
    """Why no browser test can run here, or None."""
    if chromium_path() is None:
        return "no Chromium on this machine (Debian: apt-get install chromium; or set EEGEXP_CHROMIUM)"
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "playwright is not installed (pip install -e '.[test]')"
    return None


@contextlib.contextmanager
def launch_chromium():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=chromium_path(), headless=True, args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()


@pytest.fixture(scope="session")
def browser():
    """A real headless Chromium (the system's, driven by Playwright). ``make test`` installs Debian's
    chromium (scripts/system-deps.sh browser); elsewhere the test is skipped with the reason."""
    why = browser_unavailable()
    if why:
        pytest.skip(why)
    with launch_chromium() as b:
        yield b
