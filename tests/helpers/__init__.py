"""What the tests share besides fixtures: the checkout's paths, a quick capture's overrides, the
system Chromium (driven by Playwright), and the RTDE server (:mod:`.rtde_server`)."""

import atexit
import contextlib
import os
import shutil
import subprocess
import sys
import threading
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PYTHON = sys.executable
NAMES = ["Fz", "FC1", "FC2", "C3", "Cz", "C4", "CPz", "Pz"]  # the electrodes of conf/config.yaml's eeg_cap


# The shared study (tests/conftest.py: ``study``): the tiny experiment, smaller. Hydra overrides for
# the stages; ``snakemake_config`` gives the same as Snakemake ``--config`` entries. Its grid: both
# architectures and both targets with the depth channel (RGBD, D), 8 runs; RGB-only training is run by
# the sweep test (tests/integration/test_train.py) and the cluster's cancelled training, and every
# modality's input by tests/unit/test_learn.py; `make demo` trains all 12.
STUDY_OVERRIDES = ["capture.sessions.train.n_frames=12", "capture.sessions.test.n_frames=5", "dataset.scale=0.25",
                   "grid.modalities=[rgbd,d]",
                   "evaluate.latency_runs=3", "evaluate.runtimes=[torch]"]  # the other runtimes: test_predict
STUDY_RUNS = 8  # 2 architectures x 2 modalities x 2 targets
STUDY_FRAMES = {"calib": 14, "train": 12, "test": 5}
CACHED_RULES = ["dataset", "train"]  # the shared study keeps their outputs in a between-workflow cache


def snakemake_config(overrides: list[str]) -> list[str]:
    """Dotted Hydra overrides as Snakemake ``--config`` entries, one nested mapping per top-level key:
    ``["a.b=1", "a.c=2"]`` -> ``["a={b: 1, c: 2}"]`` (the workflow flattens them back)."""
    import yaml

    tree: dict = {}
    for o in overrides:
        key, value = o.split("=", 1)
        *parents, leaf = key.split(".")
        node = tree
        for k in parents:
            node = node.setdefault(k, {})
        node[leaf] = yaml.safe_load(value)
    return [f"{k}={yaml.safe_dump(v, default_flow_style=True).strip()}" if isinstance(v, dict) else f"{k}={v}"
            for k, v in tree.items()]


# Every Snakemake run of the tests passes --nolock. Snakemake 9.27 deletes the whole .snakemake/locks
# folder when a run ends, the lock files of other runs with it, and a run that was building its DAG
# meanwhile then fails to write its own (FileNotFoundError: .snakemake/locks/0.input.lock). The two
# test workers run Snakemake in the one checkout side by side, each run on a results folder of its
# own (the shared study's are serialized by tests/conftest.py), so the lock guards nothing here.
def snakemake_cmd(args, module: str = "snakemake") -> list[str]:
    """The command line ``python -m snakemake --nolock ARGS`` (run it in the checkout, ``ROOT``); ``module``
    another entry point to Snakemake's command line (tests.helpers.slurm_snakemake)."""
    return [sys.executable, "-m", module, "--nolock", *args]


RUNNING: list[subprocess.Popen] = []  # the Snakemake runs of this process under way (tests/conftest.py stops them)


# A test's Snakemake run is ``python -m snakemake`` less its imports (1.9 s of CPU: every executor plugin,
# pandas, SQLAlchemy; then the Snakefile's eegexp modules and Hydra): forked from a warm process of this
# test worker that made them once (eegexp/prefork.py, ``--via``), in the worker's own environment (or one
# that differs from it only in what no import reads: the between-workflow cache's folder). A run in
# another environment (``env=``: SLURM's) or through another module starts by itself, and so does every
# run the warm process refuses (the checkout's code changed since it imported: it then ends, and the next
# run starts a new one); a run that comes while it imports waits for it. EEGEXP_WARM_SNAKEMAKE=0: every
# run by itself.
# Besides Snakemake and the Snakefile's imports: smart_open, with which Snakemake reads the Snakefile (it
# imports requests and urllib3, 140 modules), and the plugin registries filled (tests/helpers/snakemake_plugins.py):
# a forked dry run of the tiny study 0.77 machine CPU-s against 1.12 without those two (in turns, AMD EPYC)
WARM_PRELOAD = ("snakemake.cli", "eegexp.workflow", "eegexp.stages.reads", "eegexp.speedups", "eegexp.reporting.tables",
                "eegexp.config.composition", "smart_open", "tests.helpers.snakemake_plugins")
_WARM: list = []  # this process's warm Snakemake: [server process, its socket, the environment it has]
# the runs under way through each warm Snakemake (the tests' and the shared study's thread's), and those
# replaced while runs were under way through them: a server ends only after its last run, which ends with it
_USING: dict[str, int] = {}
_REPLACED: dict[str, subprocess.Popen] = {}
_LOCK = threading.Lock()


def _worker_env() -> dict[str, str]:
    """This process's environment less what pytest changes at every test (``PYTEST_CURRENT_TEST``)."""
    return {k: v for k, v in os.environ.items() if k != "PYTEST_CURRENT_TEST"}


def _use_warm_snakemake() -> str | None:
    """The socket of this process's warm Snakemake for one run (give it back with :func:`_done_with`),
    started here where none runs or where this process's environment has changed since it started (an
    import here sets a variable: cv2 its library path), or None with ``EEGEXP_WARM_SNAKEMAKE=0``. A run
    that asks a new one while it imports waits for it; the one it replaces ends after its last run."""
    import tempfile

    if os.environ.get("EEGEXP_WARM_SNAKEMAKE") == "0":
        return None
    env = _worker_env()
    with _LOCK:
        if not _WARM or _WARM[0].poll() is not None or _WARM[2] != env:
            if not _WARM:
                atexit.register(_stop_warm)
            else:
                _REPLACED[_WARM[1]] = _WARM[0]
                _stop_replaced()
            folder = Path(tempfile.mkdtemp(prefix="eegexp-warm-snakemake-"))
            sock = folder / "socket"
            _WARM[:] = [start_prefork_server(sock, folder / "log", env, "--preload", ",".join(WARM_PRELOAD),
                                             "--entry", "snakemake.cli:main"), str(sock), env]
        _USING[_WARM[1]] = _USING.get(_WARM[1], 0) + 1
        return _WARM[1]


def _done_with(sock: str) -> None:
    with _LOCK:
        _USING[sock] -= 1
        _stop_replaced()


def _stop_server(process: subprocess.Popen, sock: str) -> None:
    process.terminate()
    process.wait()
    shutil.rmtree(Path(sock).parent, ignore_errors=True)


def _stop_replaced() -> None:
    """End the replaced warm Snakemakes no run uses any more (under :data:`_LOCK`)."""
    for sock in [s for s in _REPLACED if not _USING.get(s)]:
        _USING.pop(sock, None)
        _stop_server(_REPLACED.pop(sock), sock)


def _stop_warm() -> None:
    """End this process's warm Snakemakes (at its exit: their runs under way end with them) and remove
    their folders."""
    for sock, process in [*_REPLACED.items(), *([(_WARM[1], _WARM[0])] if _WARM else [])]:
        _stop_server(process, sock)


def snakemake(args, module: str = "snakemake", warm: bool = True, **kw):
    """:func:`snakemake_cmd` run in the checkout (forked from the warm Snakemake where it can be: see
    :data:`WARM_PRELOAD`); the completed process (output captured). While it runs it is in
    :data:`RUNNING`, where the shared study's background build can stop it. ``warm=False``: a run of its
    own, for a run while a module of the checkout is edited: the warm Snakemake, asked then, would refuse
    it and end (it imported the module as it was), and the one started after it would import the edit."""
    from eegexp.prefork import env_difference

    cmd = snakemake_cmd(args, module)
    env = {k: v for k, v in kw.pop("env", os.environ).items() if k != "PYTEST_CURRENT_TEST"}
    # the warm one where the run's environment is the worker's but for what no import reads (the shared
    # study's and test_cache's between-workflow cache)
    forkable = warm and module == "snakemake" and env_difference(env, _worker_env()) is None
    sock = _use_warm_snakemake() if forkable else None
    if sock is not None:
        cmd = [sys.executable, "-m", "eegexp.prefork", "--via", sock, "snakemake.cli:main", *cmd[3:]]
    try:
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, **kw)
        RUNNING.append(proc)
        try:
            out, err = proc.communicate()
        finally:
            RUNNING.remove(proc)
    finally:
        if sock is not None:
            _done_with(sock)
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def job_counts(stdout: str) -> dict[str, int]:
    """The job table of a Snakemake dry run: rule -> number of jobs."""
    import re

    stats = stdout.split("Job stats:")[1].split("total")[0]
    return {k: int(v) for k, v in re.findall(r"^(\w+)\s+(\d+)\s*$", stats, flags=re.M)}


def small_capture_overrides(out_dir, session="test", n=3):
    """Overrides for a quick capture of one session into ``out_dir``."""
    return [f"session={session}", f"out_dir={out_dir}", f"capture.sessions.{session}.n_frames={n}"]


def train_cfg(root, base, out, *extra):
    """A composed config for a quick training run on the shared study's train dataset."""
    from eegexp.config.composition import compose

    return compose(base + ["model=densenet121", "modality=rgbd", "target=2d", f"out_dir={out}",
                           f"train.dataset_dir={root / 'dataset' / 'train'}", *extra])


CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync"]


def start_prefork_server(sock: Path, log: Path, env: dict, *args: str) -> subprocess.Popen:
    """A prefork server (eegexp/prefork.py) at ``sock`` in ``env``, its lines into ``log``, with more
    ``--serve`` options (``--preload``, ``--entry``); it imports while the caller goes on (wait for
    ``"serving at"`` in ``log``), and ends with the calling process at the latest."""
    with open(log, "w") as out:
        return subprocess.Popen([PYTHON, "-m", "eegexp.prefork", "--serve", str(sock), "--parent", str(os.getpid()), *args],
                                cwd=ROOT, env=env,
                                stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT)


def wait_for_line(log: Path, text: str, proc: subprocess.Popen, timeout: float = 300) -> None:
    """Until ``text`` is in the file ``log`` (an event, polled); fails where ``proc`` ends first, or after
    ``timeout`` seconds."""
    import time

    deadline = time.monotonic() + timeout
    while not (log.exists() and text in log.read_text()):
        assert proc.poll() is None, f"ended before {text!r}:\n{log.read_text()[-2000:]}"
        assert time.monotonic() < deadline, f"waited {timeout:.0f} s for {text!r} in {log}"
        time.sleep(0.05)


def chromium_path() -> str | None:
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
