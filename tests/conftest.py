"""Fixtures shared by the unit, integration and e2e tests; plain helpers are in tests/helpers/."""

import gc
import os
import shutil
import tempfile
import threading
from pathlib import Path

import numpy as np
import pytest

from tests.helpers import browser_unavailable, launch_chromium

if "PYTEST_XDIST_WORKER" in os.environ:
    # two test workers share the machine's cores: one OpenMP thread each (and in the stage processes
    # they start; Snakemake's jobs get their rules' threads), or both workers' torch threads spin for
    # the same cores
    os.environ.setdefault("OMP_NUM_THREADS", "1")


# what the tests write at their peak, in the temporary folder: 1.5 GB (2.3 GB before a finished last.pt dropped
# its weights), the shared trained study 0.9 GB of it;
# sampled with du every 10 s through a clean `make test`
TMP_PEAK = 1.6e9


def _tmp_free(config) -> tuple[Path, int]:
    """Where the tests write (``--basetemp`` or the temporary folder) and the bytes free there."""
    root = Path(config.option.basetemp or tempfile.gettempdir())
    return root, shutil.disk_usage(root if root.exists() else root.parent).free


def pytest_report_header(config):
    root, free = _tmp_free(config)
    return f"disk: {free / 1e9:.1f} GB free in {root} (the tests write up to {TMP_PEAK / 1e9:.1f} GB there)"


def pytest_sessionstart(session):
    """A disk too full for the whole suite's files (`make test`: pytest with no paths given) fails the
    run at its start, in one line, instead of most of its tests in the middle with ENOSPC."""
    config = session.config
    if hasattr(config, "workerinput") or config.args_source != pytest.Config.ArgsSource.TESTPATHS:
        return
    root, free = _tmp_free(config)
    if free < TMP_PEAK:
        raise pytest.UsageError(f"{root}: {free / 1e9:.2f} GB free, and the tests write up to "
                                f"{TMP_PEAK / 1e9:.1f} GB there; free some space or pass --basetemp=DIR elsewhere")


def pytest_unconfigure(config):
    """The test process ends: no last garbage collection over torch and the rest (1.3 s at exit), as in
    the stage apps (``eegexp.stages.run_app``)."""
    gc.freeze()


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def compose_cfg():
    """Compose the real config tree with overrides (validated), like a stage app does."""
    from eegexp.config.composition import compose

    def _compose(*overrides: str):
        return compose(list(overrides))

    return _compose


@pytest.fixture
def env():
    e = dict(os.environ)
    e.pop("HYDRA_FULL_ERROR", None)
    return e


_BUILT: dict = {}  # once_per_run's results without test workers


def once_per_run(tmp_path_factory, name, build):
    """``build(folder)`` once for the whole test run, its JSON-able result shared by every pytest-xdist
    worker (``make test`` runs two): the first worker to ask builds it under a file lock in the run's
    shared temporary folder, the others wait for it and read the result. A failed build is recorded,
    so the other worker fails at once with its message rather than building again. Without xdist,
    built once in this process (a study that the trained study's fixture extends is the one the
    study's fixture handed out)."""
    import json

    from filelock import FileLock

    if "PYTEST_XDIST_WORKER" not in os.environ:  # one process: built once, kept for the session
        if name not in _BUILT:
            _BUILT[name] = build(tmp_path_factory.mktemp(name))
        return _BUILT[name]
    shared = tmp_path_factory.getbasetemp().parent  # the run's folder, above each worker's own
    done = shared / f"{name}.json"
    with FileLock(str(shared / f"{name}.lock")):
        if not done.exists():
            try:
                result = {"value": build(shared / name)}
            except BaseException as e:
                done.write_text(json.dumps({"error": f"{type(e).__name__}: {e}"[:4000]}))
                raise
            done.write_text(json.dumps(result))
        result = json.loads(done.read_text())
    if "error" in result:
        pytest.fail(f"{name}, built by the other test worker, failed: {result['error']}")
    return result["value"]


@pytest.fixture(scope="session")
def dry_results(tmp_path_factory):
    """One results folder for the dry runs of the tests (nothing is written there), shared by the test
    workers: after a config's first dry run, the others find the workflow's cache current (a cold
    start composes the config of every job, 6 s of CPU)."""
    def make(folder):
        folder.mkdir(exist_ok=True)
        return str(folder)

    return Path(once_per_run(tmp_path_factory, "dry_results", make))


STUDY_FIXTURES = ("study", "trained_study")


def study_cache(results: Path) -> dict:
    """The between-workflow cache the shared study keeps its datasets and trainings in (a folder beside it,
    ``SNAKEMAKE_OUTPUT_CACHE``), as the environment of its Snakemake runs; tests/e2e/test_cache.py makes
    the study again from it in another results folder."""
    cache = results.parent / f"{results.name}-cache"
    cache.mkdir(exist_ok=True)
    return {**os.environ, "SNAKEMAKE_OUTPUT_CACHE": str(cache)}


def build_study(results: Path) -> str:
    """The first half of the tiny experiment's DAG (smaller: tests.helpers.STUDY_OVERRIDES), up to the
    datasets and the label quality, by Snakemake, under ``results``; its datasets kept in the
    between-workflow cache (:func:`study_cache`)."""
    from eegexp.artifacts.layout import Layout
    from tests.helpers import CACHED_RULES, STUDY_OVERRIDES, snakemake, snakemake_config

    L = Layout(results / "tiny")
    targets = [L.dataset("train").meta, L.dataset("test").meta, L.label_quality]
    r = snakemake(["--cores", "2", "--cache", *CACHED_RULES, "--config",
                   *snakemake_config([f"paths.results={results}", *STUDY_OVERRIDES]), "--", *map(str, targets)],
                  env=study_cache(results))
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return str(results)


def train_study(root: Path) -> bool:
    """The rest of the shared study's DAG (its 8 trainings, their evaluations, the report, its tracking), by
    Snakemake; its trainings kept in the between-workflow cache."""
    from tests.helpers import CACHED_RULES, STUDY_OVERRIDES, STUDY_RUNS, job_counts, snakemake, snakemake_config

    config = [f"paths={{results: {root.parent}}}", *snakemake_config(STUDY_OVERRIDES)]
    r = snakemake(["-n", "--config", *config])
    expect = {"train": STUDY_RUNS, "evaluate": STUDY_RUNS, "report": 1, "track": 1, "localize": 1, "all": 1}
    assert job_counts(r.stdout) == expect, r.stdout[-3000:]
    # experiment=tiny: one thread a job, two side by side
    r = snakemake(["--cores", "2", "--cache", *CACHED_RULES, "--config", *config], env=study_cache(root.parent))
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return True


def shared_study(tmp_path_factory) -> Path:
    """The results folder of the shared study, built once for the run (waits while it is being built)."""
    return Path(once_per_run(tmp_path_factory, "study", build_study))


def shared_trained_study(tmp_path_factory) -> Path:
    """The results folder of the shared study with the rest of its DAG run, once for the run."""
    results = shared_study(tmp_path_factory)
    once_per_run(tmp_path_factory, "trained_study", lambda _: train_study(results / "tiny"))
    return results


@pytest.fixture(scope="session", autouse=True)
def study_in_the_background(request, tmp_path_factory):
    """With test workers (pytest-xdist), the shared study is built, and trained where a test needs that,
    from the run's start in a thread beside the tests, so that its Snakemake runs while the first tests
    wait (the RTDE tests on their timeouts, the SLURM tests on their cluster's status checks: a minute of
    two idle cores before). Both workers start one; the file lock of ``once_per_run`` lets one build,
    and a test that needs the study waits for it there. Only where a selected test asks for it; at the
    end, a build still running is waited for (the other worker's tests may need it), or stopped where
    the run is stopping (-x)."""
    wanted = {f for item in request.session.items for f in getattr(item, "fixturenames", ())}
    if "PYTEST_XDIST_WORKER" not in os.environ or not wanted & set(STUDY_FIXTURES):
        yield
        return

    def build():
        try:
            (shared_trained_study if "trained_study" in wanted else shared_study)(tmp_path_factory)
        except BaseException:  # noqa: BLE001  (the tests that need the study report it, from once_per_run)
            pass

    tmp_path_factory.getbasetemp()  # made here, not by two threads at once
    thread = threading.Thread(target=build, name="shared study", daemon=True)
    thread.start()
    yield
    if request.session.shouldstop or request.session.shouldfail:
        from tests.helpers import RUNNING

        for proc in list(RUNNING):
            proc.terminate()
    thread.join()


@pytest.fixture(scope="session")
def study(tmp_path_factory):
    """The one small simulated study the tests share, made by Snakemake itself: the DAG of the tiny
    experiment (smaller: tests.helpers.STUDY_OVERRIDES) up to the datasets and the label quality.
    The e2e test runs the rest of the same DAG on it (training, evaluation, report), so the whole
    DAG goes through Snakemake once and nothing is captured twice, whichever worker asks first.
    Returns (root, overrides)."""
    from tests.helpers import STUDY_OVERRIDES

    results = shared_study(tmp_path_factory)
    return results / "tiny", [f"paths.results={results}", *STUDY_OVERRIDES]


@pytest.fixture(scope="session")
def trained_study(study, tmp_path_factory):
    """The shared study with the rest of its DAG run by Snakemake on this machine: the 8 trainings,
    their evaluations and the report. The e2e test checks it; the cluster test compares its own run
    with it. Returns (root, overrides)."""
    shared_trained_study(tmp_path_factory)
    return study


@pytest.fixture(scope="session")
def browser():
    """A real headless Chromium (the system's, driven by Playwright). ``make test`` installs Debian's
    chromium (scripts/system-deps.sh browser); elsewhere the test is skipped with the reason."""
    why = browser_unavailable()
    if why:
        pytest.skip(why)
    with launch_chromium() as b:
        yield b
