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
    """The one small simulated study the tests share, made by Snakemake itself: the DAG of the tiny
    experiment (smaller: tests.helpers.STUDY_OVERRIDES) up to the datasets and the label quality.
    The e2e test runs the rest of the same DAG on it (training, evaluation, report), so the whole
    DAG goes through Snakemake once and nothing is captured twice. Returns (root, overrides)."""
    from eegexp.artifacts.layout import Layout
    from tests.helpers import STUDY_OVERRIDES, snakemake, snakemake_config

    results = tmp_path_factory.mktemp("study")
    L = Layout(results / "tiny")
    targets = [L.dataset("train").meta, L.dataset("test").meta, L.label_quality]
    r = snakemake(["--cores", "2", "--config", *snakemake_config([f"paths.results={results}", *STUDY_OVERRIDES]), "--",
                   *map(str, targets)])
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return L.root, [f"paths.results={results}", *STUDY_OVERRIDES]


@pytest.fixture(scope="session")
def trained_study(study):
    """The shared study with the rest of its DAG run by Snakemake on this machine: the 12 trainings,
    their evaluations and the report. The e2e test checks it; the cluster test compares its own run
    with it. Returns (root, overrides)."""
    from tests.helpers import JOB_THREADS, STUDY_OVERRIDES, job_counts, snakemake, snakemake_config

    root, overrides = study
    config = [f"paths={{results: {root.parent}}}", *snakemake_config(STUDY_OVERRIDES)]
    r = snakemake(["-n", "--config", *config])
    assert job_counts(r.stdout) == {"train": 12, "evaluate": 12, "report": 1, "all": 1}, r.stdout[-3000:]
    r = snakemake(["--cores", "2", *JOB_THREADS, "--config", *config])
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return root, overrides


@pytest.fixture(scope="session")
def browser():
    """A real headless Chromium (the system's, driven by Playwright). ``make test`` installs Debian's
    chromium (scripts/system-deps.sh browser); elsewhere the test is skipped with the reason."""
    why = browser_unavailable()
    if why:
        pytest.skip(why)
    with launch_chromium() as b:
        yield b
