"""The prefork server (eegexp/prefork.py): a job forked from it is the job's own process to whoever runs,
reads or kills it, and a job it cannot run as a new process would starts by itself."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.helpers import ROOT, start_prefork_server, wait_for_line

JOB = "tests.helpers.prefork_job:main"
CLIENT = ("import sys; from eegexp.prefork import run_via_server; r = run_via_server(sys.argv[1:]); "
          "print('by itself' if r is None else r); sys.exit(0 if r is None else r)")


def wait_for(cond, what: str, timeout: float = 300):
    """Until ``cond()`` is true (an event, polled), failing after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            pytest.fail(f"waited {timeout:.0f} s for {what}")
        time.sleep(0.05)


def gone(pid: int) -> bool:
    """Whether the process has ended (a zombie not yet reaped counts)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
    except (FileNotFoundError, ProcessLookupError):
        return True


@pytest.fixture
def server(tmp_path, env):
    """A server with the job of tests/helpers/prefork_job.py, preloading a module of its own (it sets a
    variable when imported); its socket, environment, log and the module's file."""
    probe = tmp_path / "mods" / "prefork_probe.py"
    probe.parent.mkdir()
    probe.write_text("import os\nos.environ['PREFORK_IMPORTED'] = 'by the import'\n")
    env = {**env, "PYTHONPATH": os.pathsep.join([str(probe.parent), str(ROOT)])}
    sock, log = tmp_path / "socket", tmp_path / "server.log"
    proc = start_prefork_server(sock, log, env, "--preload", "prefork_probe", "--entry", JOB)
    wait_for_line(log, "serving at", proc)
    yield {"socket": sock, "env": {**env, "EEGEXP_PREFORK": str(sock)}, "log": log, "probe": probe, "proc": proc}
    proc.terminate()
    proc.wait(timeout=60)


def client(server, *argv, env=None, **kw):
    return subprocess.run([sys.executable, "-c", CLIENT, *argv], cwd=kw.pop("cwd", ROOT), env=env or server["env"],
                          capture_output=True, text=True, timeout=120, **kw)


def test_a_forked_job_has_the_commands_streams_folder_and_environment(server, tmp_path):
    r = client(server, "show", "x=1", env={**server["env"], "PREFORK_PROBE": "the job's", "TMPDIR": str(tmp_path)},
               input="from stdin", cwd=tmp_path)
    # PREFORK_PROBE differs from the server's environment: refused, the job starts by itself
    assert r.stdout.strip() == "by itself" and "PREFORK_PROBE is not the server's" in r.stderr
    # so does one of other threads (Snakemake sets them per rule), said so
    threads = {v: "3" for v in ("OMP_NUM_THREADS", "GOTO_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
    r = client(server, "show", env={**server["env"], **threads}, input="")
    assert r.stdout.strip() == "by itself" and "its 3 threads (OMP_NUM_THREADS) are not the server's" in r.stderr, r.stderr
    r = client(server, "show", "x=1", env={**server["env"], "TMPDIR": str(tmp_path)}, input="from stdin", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    shown = json.loads(r.stdout.splitlines()[0])
    assert shown["cwd"] == str(tmp_path) and shown["stdin"] == "from stdin" and shown["argv"] == ["show", "x=1"]
    assert r.stderr == "a line on stderr\n"
    assert shown["ppid"] == server["proc"].pid and shown["pgid"] == shown["pid"]  # forked, in a group of its own
    assert shown["imported"] == "by the import"  # what the server's imports set, as a job's own would
    assert f"job {shown['pid']}: show" in server["log"].read_text()


def test_a_command_via_a_server_runs_its_entry_there_or_else_here(server, tmp_path):
    """``python -m eegexp.prefork --via SOCKET MODULE:FUNCTION ARGS``: another entry than the stages' (the
    tests' warm Snakemake), forked by that server, or run in the command's own process where none answers;
    ``sys.argv`` the same either way."""
    def via(sock, *argv):
        proc = subprocess.Popen([sys.executable, "-m", "eegexp.prefork", "--via", str(sock), JOB, *argv], cwd=ROOT,
                                env=server["env"], stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        out, err = proc.communicate(timeout=120)
        return proc, out, err

    proc, out, err = via(server["socket"], "show", "a=1")
    assert proc.returncode == 0, err
    forked = json.loads(out.splitlines()[0])
    assert forked["ppid"] == server["proc"].pid and forked["argv"] == ["show", "a=1"]
    proc, out, err = via(tmp_path / "no-socket", "show", "a=1")
    assert proc.returncode == 0, err
    here = json.loads(out.splitlines()[0])
    assert here["pid"] == proc.pid and here["imported"] is None
    assert forked["sys_argv"] == here["sys_argv"] and here["sys_argv"][1:] == ["show", "a=1"]
    assert via(server["socket"], "exit", "3")[0].returncode == 3
    r = subprocess.run([sys.executable, "-m", "eegexp.prefork", "--via", str(server["socket"])], cwd=ROOT,
                       env=server["env"], capture_output=True, text=True, timeout=120)
    assert r.returncode != 0 and r.stderr.startswith("usage: python -m eegexp.prefork --via SOCKET MODULE:FUNCTION")


def test_exit_statuses_pass_through(server):
    assert client(server, "exit", "3").returncode == 3
    r = client(server, "raise")
    assert r.returncode == 1 and "RuntimeError: a failing job" in r.stderr
    wait_for(lambda: "exit 1" in server["log"].read_text(), "the server's record of the failed job")


def test_a_changed_module_ends_the_server_and_its_jobs_start_by_themselves(server):
    assert client(server, "exit", "0").returncode == 0
    server["probe"].write_text(server["probe"].read_text() + "# changed\n")
    r = client(server, "exit", "0")
    assert r.stdout.strip() == "by itself" and "prefork_probe.py changed since the server imported it" in r.stderr
    server["proc"].wait(timeout=60)  # no job left: it ends
    assert "changed on disk" in server["log"].read_text()
    r = client(server, "exit", "0")  # and no server answers
    assert r.stdout.strip() == "by itself" and r.stderr == ""


@pytest.mark.parametrize("kill", ["SIGKILL", "SIGTERM"])
def test_a_killed_command_takes_its_child_with_it(server, tmp_path, kill):
    pidfile = tmp_path / "pid"
    proc = subprocess.Popen([sys.executable, "-m", "eegexp.prefork", "wait", str(pidfile)], cwd=ROOT, env=server["env"])
    wait_for(pidfile.exists, "the job to start")
    child = int(pidfile.read_text())
    assert child != proc.pid
    proc.send_signal(getattr(signal, kill))
    assert proc.wait(timeout=60) == -getattr(signal, kill)  # SIGTERM: passed on, and the command dies of it
    wait_for(lambda: gone(child), "the child to end")


def test_a_killed_server_takes_its_children_and_their_commands_say_so(server, tmp_path):
    pidfile = tmp_path / "pid"
    proc = subprocess.Popen([sys.executable, "-m", "eegexp.prefork", "wait", str(pidfile)], cwd=ROOT, env=server["env"],
                            stderr=subprocess.PIPE, text=True)
    wait_for(pidfile.exists, "the job to start")
    server["proc"].kill()
    assert proc.wait(timeout=60) == 1
    assert "ended before its job did" in proc.stderr.read()
    wait_for(lambda: gone(int(pidfile.read_text())), "the child to end")


def test_no_server_or_slurm_and_the_job_starts_by_itself(tmp_path, env):
    assert client({"env": {**env, "EEGEXP_PREFORK": str(tmp_path / "none")}}, "exit", "0").stdout.strip() == "by itself"
    r = subprocess.run([sys.executable, "-m", "eegexp.prefork", "--help"], cwd=ROOT, capture_output=True, text=True,
                       env={**env, "EEGEXP_PREFORK": str(tmp_path / "none"), "SLURM_JOB_ID": "1"})
    assert r.returncode == 0 and r.stdout.startswith("usage: eegexp <stage>")  # eegexp's own CLI, run here


def test_the_folders_of_servers_whose_run_has_ended_are_removed(tmp_path):
    """A run killed outright leaves its server's folder (the socket in it) behind; the next run's start
    removes it, and only it: a live run's folder stays."""
    from eegexp.prefork import FOLDER, remove_stale_folders

    ended = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    dead, live = (tmp_path / (FOLDER.format(pid=p) + "x1y2") for p in (ended.stdout.strip(), os.getpid()))
    for d in (dead, live):
        d.mkdir()
        (d / "socket").touch()
    (tmp_path / "eegexp-prefork-other").mkdir()  # not a server's name: left alone
    assert remove_stale_folders(tmp_path) == [dead]
    assert not dead.exists() and live.exists() and (tmp_path / "eegexp-prefork-other").exists()


def test_a_job_that_comes_while_the_server_imports_waits_and_is_forked(tmp_path, env):
    """The socket listens before the imports: a job that asks meanwhile is queued, not turned away to
    import the same modules beside the server, and is forked once the imports are done."""
    release = tmp_path / "release"
    slow = tmp_path / "mods" / "prefork_slow.py"
    slow.parent.mkdir()
    slow.write_text(f"import os, time\nwhile not os.path.exists({str(release)!r}):\n    time.sleep(0.02)\n")
    env = {**env, "PYTHONPATH": os.pathsep.join([str(slow.parent), str(ROOT)])}
    sock, log = tmp_path / "socket", tmp_path / "server.log"
    proc = start_prefork_server(sock, log, env, "--preload", "prefork_slow", "--entry", JOB)
    try:
        wait_for(sock.exists, "the server's socket")
        job = subprocess.Popen([sys.executable, "-c", CLIENT, "show"], cwd=ROOT, env={**env, "EEGEXP_PREFORK": str(sock)},
                               stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        wait_for(lambda: job.poll() is not None or "job " in log.read_text() or _queued(sock),
                 "the job's connection in the server's queue")
        assert job.poll() is None and "serving at" not in log.read_text()  # the imports are still running
        release.touch()
        out, err = job.communicate(timeout=120)
        assert job.returncode == 0, err
        assert json.loads(out.splitlines()[0])["ppid"] == proc.pid  # forked by the server, not by itself
    finally:
        proc.terminate()
        proc.wait(timeout=60)


def _queued(sock: Path) -> bool:
    """Whether a connection waits in the queue of the listening Unix socket ``sock``: the kernel's end of
    a connection not yet accepted is named by the listener's path in ``/proc/net/unix`` beside it."""
    lines = Path("/proc/net/unix").read_text().splitlines()[1:]
    return sum(line.split()[-1] == str(sock) for line in lines if len(line.split()) >= 8) > 1


def test_a_runs_servers_one_for_each_thread_count_take_the_jobs_of_their_threads(tmp_path, monkeypatch):
    """``start``: a server for each thread count of the run's stage jobs, in one folder; a job goes to the
    server of its threads (``OMP_NUM_THREADS``, as Snakemake sets it), which imports its stage once for
    every job of that stage, and a job of threads no server has starts by itself, without a word. Torch
    is imported first by the servers of the thread counts asked for (here the one-thread server's)."""
    from eegexp import prefork

    monkeypatch.setenv("PYTHONPATH", str(ROOT))
    monkeypatch.delenv(prefork.ENV, raising=False)
    log = tmp_path / "prefork.log"
    servers = prefork.start([2, 1, 2], log, torch=[1])
    try:
        folder = os.environ[prefork.ENV]
        assert folder == servers.folder and len(servers.processes) == 2
        assert sorted(os.listdir(folder)) == ["threads-1.socket", "threads-2.socket"]  # listening from the start

        def job(threads, *argv):
            return subprocess.run([sys.executable, "-m", "eegexp.prefork", *argv], cwd=ROOT, capture_output=True, text=True,
                                  env={**os.environ, **{v: threads for v in prefork.THREAD_VARS}}, timeout=300)

        for threads in ("1", "1", "2"):  # the capture app's Hydra, which answers --version before composing a config
            r = job(threads, "capture", "--version")
            assert r.returncode == 0 and r.stdout.startswith("Hydra ") and r.stderr == "", r.stderr
        r = job("3", "--help")
        assert r.returncode == 0 and r.stdout.startswith("usage: eegexp <stage>") and r.stderr == ""
        text = log.read_text()
        for threads, jobs in (("1", 2), ("2", 1)):
            mine = [ln for ln in text.splitlines() if ln.startswith(f"eegexp.prefork [threads-{threads}]: ")]
            assert sum(": job " in ln and ln.endswith(" capture --version") for ln in mine) == jobs, text
            assert sum("eegexp.stages.capture imported" in ln for ln in mine) == 1, text  # once a server
            assert sum(" ended: exit 0; " in ln and " CPU-s, " in ln for ln in mine) == jobs, text
        assert len(re.findall(r": job \d+: ", text)) == 3  # the job of 3 threads was nobody's
        first = dict(re.findall(r"\[threads-(\d)\]: \d+ modules imported( \(torch first\))? in", text))
        assert first == {"1": " (torch first)", "2": ""}, text
    finally:
        servers.stop()
    assert prefork.ENV not in os.environ and not Path(folder).exists()
    assert all(p.poll() is not None for p in servers.processes)
