"""Stage jobs forked from a warm process: the imports of torch, timm and the stage apps paid once a run.

Every job of a study is a new Python process, and a training or an evaluation spends 6-7 CPU-s of
its start importing torch, torchvision and timm before any work (docs/benchmarks.md, "Start-up and
exit"). So a Snakemake run on this machine starts a server beside it (:func:`start`): one process
that imports the stage apps once and listens on a Unix socket. A job's command,
``python -m eegexp.prefork <stage> [key=value ...]``, hands its arguments, working folder,
environment and standard streams to that process (:func:`run_via_server`), which forks a child that
runs ``eegexp <stage>`` as the job's own process would and passes the child's exit status back.

Where no server answers, or one cannot run the job as a new process would, the command runs the
stage itself: the results are the same either way, only the start differs. A server refuses a job
whose environment differs from its own in more than :data:`PER_JOB` (its imports read the threads'
variables, ``OMP_NUM_THREADS`` and the like, when they load), and every job once a module it imported
has changed on disk (it would run the old code). Under SLURM (``SLURM_JOB_ID``) a job always starts by
itself, where SLURM placed it.

A job through the server stays a process of its own for whoever kills it: a signal its command gets
is passed to the child's process group, the child is killed when its command dies (SIGKILL included)
or the server does, and a child killed by a signal makes its command die of that signal. What it
does not stay is a child of its command: Snakemake's ``benchmark:`` files, which measure the job's
command and what it started, count the command's CPU and memory, not the child's.
"""

from __future__ import annotations

import argparse
import atexit
import ctypes
import importlib
import io
import json
import os
import selectors
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ENV = "EEGEXP_PREFORK"  # the server's socket; unset, empty or 0: every job starts by itself
# variables that differ between a run's jobs, or between them and the run, or between runs, and that no
# import reads: the per-job temporary folders Snakemake sets (its tmpdir resource), what the shell of a
# job's command sets or drops (a non-interactive bash has no prompts), and the folder of Snakemake's
# between-workflow cache (read when a run opens its cache, never by an import)
PER_JOB = frozenset({"TMPDIR", "TMP", "TEMP", "TEMPDIR", "_", "SHLVL", "PWD", "OLDPWD", "PS1", "PS2", ENV,
                     "SNAKEMAKE_OUTPUT_CACHE"})
# what Snakemake sets to a job's threads, and what the server's imports read when they load
THREAD_VARS = ("OMP_NUM_THREADS", "GOTO_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
               "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS")
# the stage apps whose imports the server makes once: those of the jobs that import torch
PRELOAD = ("eegexp.stages.train", "eegexp.stages.evaluate", "eegexp.stages.predict", "eegexp.stages.adapt",
           "eegexp.stages.localize")
ENTRY = "eegexp.cli:main"  # what a child runs with the job's arguments
FORWARDED = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP, signal.SIGQUIT, signal.SIGUSR1, signal.SIGUSR2)
_HEADER = struct.Struct("!I")
_PR_SET_PDEATHSIG = 1


# -- the job's side ------------------------------------------------------------------------------

def main(argv: list[str] | None = None) -> None:
    """``python -m eegexp.prefork <stage> ...``: the stage forked by the server where one takes it,
    else run here, as ``eegexp <stage> ...``. ``python -m eegexp.prefork --via SOCKET MODULE:FUNCTION
    ARGS ...``: the same for another server's entry (``--entry``), run here as ``FUNCTION(ARGS)`` where
    that server does not take it. ``python -m eegexp.prefork --serve SOCKET ...``: a server."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["--serve"]:
        p = argparse.ArgumentParser(prog="python -m eegexp.prefork")
        p.add_argument("--serve", metavar="SOCKET", required=True)
        p.add_argument("--parent", type=int, help="end when this process does")
        p.add_argument("--preload", default=",".join(PRELOAD), help="modules to import, comma-separated")
        p.add_argument("--entry", default=ENTRY, help="module:function a child runs with the job's arguments")
        a = p.parse_args(argv)
        serve(a.serve, a.preload.split(",") if a.preload else [], a.entry, a.parent)
        return
    path, entry = None, ENTRY
    if argv[:1] == ["--via"]:
        if len(argv) < 3 or ":" not in argv[2]:
            sys.exit("usage: python -m eegexp.prefork --via SOCKET MODULE:FUNCTION [ARGS ...]")
        path, entry, argv = argv[1], argv[2], argv[3:]
    status = run_via_server(argv, path)
    if status is None:
        sys.argv = [sys.argv[0], *argv]  # as a child of the server has them
        load_entry(entry)(argv)
        return
    if status < 0:  # the child died of a signal: so does its command, as a shell reports it
        signal.signal(-status, signal.SIG_DFL)
        os.kill(os.getpid(), -status)
    sys.exit(status)


def run_via_server(argv: list[str], path: str | None = None) -> int | None:
    """Run the server's entry with ``argv`` in a child of the server at ``path`` (default:
    ``$EEGEXP_PREFORK``), with this process's folder, environment and standard streams. Its exit
    status (minus the signal that killed it), or None where no server takes the job: then nothing of
    it has run, and where a server refused it, a line on stderr says why."""
    path = os.environ.get(ENV, "") if path is None else path
    if path in ("", "0") or "SLURM_JOB_ID" in os.environ:
        return None
    conn = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        conn.connect(path)
        body = json.dumps({"argv": argv, "argv0": sys.argv[0], "cwd": os.getcwd(), "env": dict(os.environ)}).encode()
        socket.send_fds(conn, [_HEADER.pack(len(body)) + body], [0, 1, 2])
        reader = conn.makefile("r")
        first = json.loads(reader.readline() or "{}")
    except (OSError, ValueError):
        conn.close()
        return None  # no server there (not started yet, or gone): the job starts by itself
    if "pid" not in first:
        sys.stderr.write(f"eegexp.prefork: this job starts a process of its own: {first.get('refused', 'no answer')}\n")
        conn.close()
        return None
    pid = int(first["pid"])

    def forward(signum, frame):
        try:
            os.killpg(pid, signum)
        except ProcessLookupError:
            pass

    for s in FORWARDED:
        signal.signal(s, forward)
    line = reader.readline()
    if not line:
        sys.stderr.write(f"eegexp.prefork: the server at {path} ended before its job did\n")
        return 1
    return int(json.loads(line)["exit"])


# -- the server's side ---------------------------------------------------------------------------

def module_files() -> dict[str, tuple[int, int]]:
    """The source and extension files of every imported module, with their mtime and size."""
    files = {}
    for m in list(sys.modules.values()):
        f = getattr(m, "__file__", None)
        if f:
            try:
                st = os.stat(f)
            except OSError:
                continue
            files[f] = (st.st_mtime_ns, st.st_size)
    return files


def changed_module(files: dict[str, tuple[int, int]]) -> str | None:
    """The first of ``files`` (from :func:`module_files`) that is no longer as it was, or None."""
    for f, was in files.items():
        try:
            st = os.stat(f)
        except OSError:
            return f
        if (st.st_mtime_ns, st.st_size) != was:
            return f
    return None


def env_difference(job: dict[str, str], server: dict[str, str]) -> str | None:
    """How a job's environment differs from the server's beyond :data:`PER_JOB` (its threads first,
    which Snakemake sets per rule), or None."""
    order = {k: i for i, k in enumerate(THREAD_VARS)}
    keys = sorted((job.keys() | server.keys()) - PER_JOB, key=lambda k: (order.get(k, len(order)), k))
    for k in keys:
        if job.get(k) != server.get(k):
            if k in THREAD_VARS:
                return f"its {job.get(k) or 'default'} threads ({k}) are not the server's {server.get(k) or 'default'}"
            return f"its environment's {k} is not the server's"
    return None


def load_entry(entry: str):
    """The function ``module:function`` names (the module imported)."""
    module, _, function = entry.partition(":")
    return getattr(importlib.import_module(module), function)


def serve(path: str, preload=PRELOAD, entry: str = ENTRY, parent: int | None = None, log=None) -> None:
    """Import ``preload``, then listen on the Unix socket ``path`` and fork a child for each job asked
    for, which runs ``entry`` (``module:function``, given the job's arguments). Until SIGTERM, the
    ``parent`` process's end, or (once a module it imported changed on disk) its last child's end.
    The socket is there only once the imports are done: a job before then starts by itself."""
    _Server(path, preload, entry, parent, log or sys.stderr).run()


class _Server:
    def __init__(self, path, preload, entry, parent, log):
        t0, self.env = time.perf_counter(), dict(os.environ)
        for m in preload:
            importlib.import_module(m)
        self.entry = load_entry(entry)
        self.files = module_files()
        # what the imports set in the environment (cv2 sets LD_LIBRARY_PATH, torch its inductor cache):
        # a job's own imports would set it too, so it is applied to each job's environment
        self.imported = {k: os.environ.get(k) for k in self.env.keys() | os.environ.keys()
                         if os.environ.get(k) != self.env.get(k)}
        self.path, self.parent, self.log = path, parent, log
        self.stopping: list[str] = []
        self.stale: str | None = None
        self.jobs: dict[int, socket.socket] = {}  # child pid -> its command's connection
        signal.signal(signal.SIGTERM, lambda *a: self.stopping.append("SIGTERM"))
        # a Ctrl-C at the terminal reaches each job through its command (which passes it on), not by
        # the server's end, which would kill every child before it could act on it
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        self.wake_r, self.wake_w = os.pipe()
        os.set_blocking(self.wake_w, False)
        signal.set_wakeup_fd(self.wake_w)
        signal.signal(signal.SIGCHLD, lambda *a: None)  # wakes the loop through the pipe
        self.listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.listener.bind(path)
        self.listener.listen(64)
        self.sel = selectors.DefaultSelector()
        self.sel.register(self.listener, selectors.EVENT_READ)
        self.sel.register(self.wake_r, selectors.EVENT_READ)
        self.say(f"{len(self.files)} modules imported in {time.perf_counter() - t0:.1f} s; serving at {path} (pid {os.getpid()})")

    def say(self, text: str) -> None:
        self.log.write(f"eegexp.prefork: {text}\n")
        self.log.flush()

    def run(self) -> None:
        try:
            while not self.stopping and not (self.stale and not self.jobs):
                for key, _ in self.sel.select(timeout=1.0):
                    if key.fileobj is self.listener:
                        self.accept()
                    elif key.fileobj == self.wake_r:
                        os.read(self.wake_r, 4096)
                    else:  # nothing more comes from a job's command: it has ended, so does its child
                        self.sel.unregister(key.fileobj)
                        self.kill(key.data)
                self.reap()
                if self.parent is not None and os.getppid() != self.parent:
                    self.stopping.append(f"process {self.parent} ended")
        finally:
            for pid in self.jobs:
                self.kill(pid)
            self.listener.close()
            Path(self.path).unlink(missing_ok=True)
        self.say(f"stopped ({self.stopping[0] if self.stopping else f'{self.stale} changed on disk'})")

    @staticmethod
    def kill(pid: int) -> None:
        try:
            os.killpg(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass

    def accept(self) -> None:
        """Read one job's request and fork its child, or refuse it."""
        conn, _ = self.listener.accept()
        try:
            request, fds = _recv_request(conn)
        except (OSError, ValueError) as e:
            self.say(f"a request not read: {e}")
            conn.close()
            return
        self.stale = self.stale or changed_module(self.files)
        refused = (f"{self.stale} changed since the server imported it" if self.stale else
                   env_difference(request["env"], self.env) or ("no standard streams" if len(fds) != 3 else None))
        if refused:
            _send(conn, {"refused": refused})
            conn.close()
            for fd in fds:
                os.close(fd)
            return
        for stream in (sys.stdout, sys.stderr, self.log):
            stream.flush()
        pid = os.fork()
        if pid == 0:
            code = 1
            try:
                self.sel.close()
                self.listener.close()
                conn.close()
                for c in self.jobs.values():
                    c.close()
                os.close(self.wake_r)
                os.close(self.wake_w)
                code = _run_child(self.entry, request, fds, self.imported)
            except BaseException:  # before the job's own handling (its streams not yet set up): the server's log
                import traceback

                os.write(2, traceback.format_exc().encode())
            finally:
                os._exit(code)
        try:  # the child's group made here too, so that a kill of it can never come before the group
            os.setpgid(pid, pid)
        except OSError:
            pass  # the child made it first
        for fd in fds:
            os.close(fd)
        _send(conn, {"pid": pid})
        self.jobs[pid] = conn
        self.sel.register(conn, selectors.EVENT_READ, pid)
        self.say(f"job {pid}: {' '.join(request['argv'])}")

    def reap(self) -> None:
        """Report each ended child's exit status to its command."""
        while self.jobs:
            try:
                pid, status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                return
            if pid == 0:
                return
            conn = self.jobs.pop(pid, None)
            if conn is None:
                continue
            code = os.waitstatus_to_exitcode(status)
            _send(conn, {"exit": code})
            try:
                self.sel.unregister(conn)
            except KeyError:
                pass  # its command had ended already
            conn.close()
            self.say(f"job {pid} ended: {f'killed by signal {-code}' if code < 0 else f'exit {code}'}")


def _recv_request(conn: socket.socket) -> tuple[dict, list[int]]:
    conn.settimeout(10)
    data, fds, _, _ = socket.recv_fds(conn, 1 << 16, 3)
    if len(data) < _HEADER.size:
        raise ValueError("a request too short")
    (size,) = _HEADER.unpack_from(data)
    body = data[_HEADER.size:]
    while len(body) < size:
        more = conn.recv(size - len(body))
        if not more:
            raise ValueError("a request cut short")
        body += more
    conn.settimeout(None)
    return json.loads(body), fds


def _send(conn: socket.socket, message: dict) -> None:
    try:
        conn.sendall((json.dumps(message) + "\n").encode())
    except OSError:
        pass  # the job's command is gone; the loop kills its child


def _std_stream(fd: int, like):
    """A standard stream on ``fd`` as Python's start makes one: the encoding and errors of the
    server's own ``like``, line-buffered on a terminal (stderr always)."""
    binary = open(fd, "rb" if fd == 0 else "wb", closefd=False)  # noqa: SIM115  (the stream outlives this call)
    return io.TextIOWrapper(binary, encoding=like.encoding, errors=like.errors,
                            line_buffering=fd == 2 or (fd == 1 and os.isatty(fd)))


def _run_child(entry, request: dict, fds: list[int], imported: dict[str, str | None]) -> int:
    """In the forked child: become the job's process (its streams, folder, environment, signals, a
    process group of its own) and run ``entry``; the exit status, as Python's own exit makes it."""
    os.setpgid(0, 0)
    try:  # killed with the server, whose loop is what reports this child's end
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
    except (OSError, AttributeError):
        pass
    for s in (*FORWARDED, signal.SIGCHLD):
        signal.signal(s, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.set_wakeup_fd(-1)
    for i, fd in enumerate(fds):
        os.dup2(fd, i)
        os.close(fd)
    sys.stdin, sys.stdout, sys.stderr = (_std_stream(i, s) for i, s in enumerate((sys.stdin, sys.stdout, sys.stderr)))
    sys.__stdin__, sys.__stdout__, sys.__stderr__ = sys.stdin, sys.stdout, sys.stderr
    cwd = request["cwd"]
    os.chdir(cwd)
    os.environ.clear()
    os.environ.update(request["env"])
    for k, v in imported.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v
    sys.path[0] = cwd  # as ``python -m`` puts it
    sys.argv = [request.get("argv0", sys.argv[0]), *request["argv"]]  # the job's command's own
    _fresh_random_state()
    code = 0
    try:
        entry(list(request["argv"]))
    except SystemExit as e:
        code = _exit_code(e.code)
    except BaseException:
        sys.excepthook(*sys.exc_info())
        code = 1
    # Python's own exit: the non-daemon threads joined, the atexit handlers run, the streams flushed
    threading._shutdown()  # type: ignore[attr-defined]
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    return code


def _exit_code(code) -> int:
    if code is None:
        return 0
    if isinstance(code, int):
        return code
    sys.stderr.write(f"{code}\n")
    return 1


def _fresh_random_state() -> None:
    """The generators a new process seeds from the OS, seeded so (``random`` reseeds itself after a
    fork): no child draws the numbers the server would have."""
    if "numpy" in sys.modules:
        sys.modules["numpy"].random.seed()
    if "torch" in sys.modules:
        sys.modules["torch"].seed()


class ServerProcess:
    """A server process started by :func:`start`; :meth:`stop` ends it and its jobs' children."""

    def __init__(self, process: subprocess.Popen, folder: str, path: str):
        self.process, self.folder, self.path = process, folder, path

    def stop(self) -> None:
        if os.environ.get(ENV) == self.path:
            del os.environ[ENV]
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        shutil.rmtree(self.folder, ignore_errors=True)


FOLDER = "eegexp-prefork-{pid}-"  # a server's folder in the temporary one, named by the process it serves


def remove_stale_folders(tmp: Path) -> list[Path]:
    """Remove the servers' folders in ``tmp`` whose process has ended (a run killed outright leaves its
    server's folder behind, with the socket in it); the ones removed."""
    gone = []
    for d in Path(tmp).glob(FOLDER.format(pid="*") + "*"):
        pid = d.name.split("-")[2]
        if not pid.isdigit():
            continue
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            shutil.rmtree(d, ignore_errors=True)
            gone.append(d)
        except PermissionError:
            pass  # another user's process: alive
    return gone


def start(threads: int, log: Path) -> ServerProcess:
    """Start a server for this process's jobs: in the environment Snakemake gives a job of ``threads``
    threads, its lines appended to ``log``, and ``$EEGEXP_PREFORK`` set here for the jobs to find it.
    It ends with this process if :meth:`ServerProcess.stop` is not called."""
    remove_stale_folders(Path(tempfile.gettempdir()))
    folder = tempfile.mkdtemp(prefix=FOLDER.format(pid=os.getpid()))  # the user's own (mode 700)
    path = os.path.join(folder, "socket")
    env = {**os.environ, **{v: str(threads) for v in THREAD_VARS}}
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "a") as out:
        process = subprocess.Popen([sys.executable, "-m", "eegexp.prefork", "--serve", path, "--parent", str(os.getpid())],
                                   env=env, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT)
    os.environ[ENV] = path
    return ServerProcess(process, folder, path)


if __name__ == "__main__":
    main()
