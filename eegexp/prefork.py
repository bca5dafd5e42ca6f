"""Stage jobs forked from a warm process: the imports of torch, timm and the stage apps paid once a run.

Every job of a study is a new Python process, and a training or an evaluation spends 6-7 CPU-s of
its start importing torch, torchvision and timm before any work, a capture or a labels job 1-2 CPU-s
importing NumPy, OpenCV, Open3D and Hydra (docs/benchmarks.md, "Start-up and exit"). So a Snakemake run
on this machine starts servers beside it (:func:`start`), one for each thread count its stage jobs
have: a process that listens on a Unix socket and imports, once, the stage app of the first job of
each stage. A job's command, ``python -m eegexp.prefork <stage> [key=value ...]``, hands its
arguments, working folder, environment and standard streams to the server of its threads
(:func:`run_via_server`), which forks a child that runs ``eegexp <stage>`` as the job's own process
would and passes the child's exit status back. A job that comes while the server imports waits for
it rather than importing the same beside it.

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
import gc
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
from collections.abc import Iterable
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
ENTRY = "eegexp.cli:main"  # what a child runs with the job's arguments (its stage imported by the server: job_modules)
# what a run's server imports before any stage where one of its jobs' stage apps imports torch
# (eegexp.workflow.imports_torch): torch first, as a training's own process imports it. A training forked
# from a server that had imported NumPy, OpenCV and the light stages before torch ran 7 % slower
# (SE-ResNeXt50, one thread, forked in turns from either; AMD EPYC). A server whose jobs are all light
# stages (captures, labels, datasets, the report) imports none of it: 2-3 CPU-s a server
FIRST = ("torch",)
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
        p.add_argument("--fd", type=int, help="the socket's listening file descriptor, made by the caller")
        p.add_argument("--preload", default="", help="modules to import before serving, comma-separated")
        p.add_argument("--entry", default=ENTRY, help="module:function a child runs with the job's arguments")
        a = p.parse_args(argv)
        serve(a.serve, a.preload.split(",") if a.preload else [], a.entry, a.parent, listen_fd=a.fd)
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
    if os.path.isdir(path):  # a run's servers, one for each thread count (start): the one of this job's threads
        path = socket_path(path, os.environ.get("OMP_NUM_THREADS", ""))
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


def serve(path: str, preload=(), entry: str = ENTRY, parent: int | None = None, log=None,
          listen_fd: int | None = None) -> None:
    """Listen on the Unix socket ``path`` (or on ``listen_fd``, a socket bound there and listening), import
    ``preload``, then fork a child for each job asked for, which runs ``entry`` (``module:function``,
    given the job's arguments; for the stages' entry, the job's stage is imported here first). Until
    SIGTERM, the ``parent`` process's end, or (once a module it imported changed on disk) its last
    child's end. A job that comes during the imports waits for them."""
    _Server(path, preload, entry, parent, log or sys.stderr, listen_fd).run()


def job_modules(argv: list[str]) -> list[str]:
    """What a job of the stages' entry (``eegexp <stage> ...``) imports beyond the server's own imports,
    made once by the server for every job of that stage: ``eegexp.stages.<module>`` of the registry's
    stage (none for another command)."""
    from .stages import STAGES

    stage = STAGES.get(argv[0]) if argv else None
    return [f"eegexp.stages.{stage.module}"] if stage else []


class _Server:
    def __init__(self, path, preload, entry, parent, log, listen_fd=None):
        t0, self.env = time.perf_counter(), dict(os.environ)
        # listening before the imports: a job that comes meanwhile waits for them in the socket's queue
        # (rather than importing the same modules beside them), and is served once they are done
        if listen_fd is None:
            self.listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            self.listener.bind(path)
            self.listener.listen(64)
        else:  # made by start(), before any job could look for it
            self.listener = socket.socket(fileno=listen_fd)
        for m in preload:
            importlib.import_module(m)
        self.entry = load_entry(entry)
        self.lazy = entry == ENTRY  # the stage a job runs imported here for the first one (job_modules)
        self.files = module_files()
        self.imported = self.imports_set()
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
        self.sel = selectors.DefaultSelector()
        self.sel.register(self.listener, selectors.EVENT_READ)
        self.sel.register(self.wake_r, selectors.EVENT_READ)
        first = f" ({', '.join(preload)} first)" if preload else ""
        self.say(f"{len(self.files)} modules imported{first} in {time.perf_counter() - t0:.1f} s; serving at {path} "
                 f"(pid {os.getpid()})")

    def imports_set(self) -> dict[str, str | None]:
        """What the imports set in the environment (cv2 sets LD_LIBRARY_PATH, torch its inductor cache):
        a job's own imports would set it too, so it is applied to each job's environment."""
        return {k: os.environ.get(k) for k in self.env.keys() | os.environ.keys() if os.environ.get(k) != self.env.get(k)}

    def import_for(self, argv: list[str]) -> None:
        """Import the modules a job of ``argv`` imports (:func:`job_modules`) once, here, so that it and
        every later job of its stage are forked with them; their files join those watched for changes.
        A module that fails to import is left to the job, whose own import then says why."""
        todo = [m for m in job_modules(argv) if m not in sys.modules] if self.lazy else []
        if not todo:
            return
        t0, said = time.perf_counter(), None
        try:
            for m in todo:
                importlib.import_module(m)
        except Exception as e:  # noqa: BLE001  (the job's own import reports it)
            said = f"not imported here ({type(e).__name__}: {e})"
        for f, stat in module_files().items():
            self.files.setdefault(f, stat)
        self.imported = self.imports_set()
        self.say(f"{' '.join(todo)} {said or f'imported in {time.perf_counter() - t0:.1f} s'}")

    def say(self, text: str) -> None:
        name = Path(self.path).stem  # a run's servers share a log: each line says which one it is from
        self.log.write(f"eegexp.prefork{f' [{name}]' if name.startswith('threads-') else ''}: {text}\n")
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
        else:
            self.import_for(request["argv"])
        if refused or _gone(conn):  # refused, or its command ended while it waited (killed, say)
            conn.close()
            for fd in fds:
                os.close(fd)
            return
        for stream in (sys.stdout, sys.stderr, self.log):
            stream.flush()
        # what the server made, out of the child's garbage collections: a collection over it would write
        # to every page of its objects, and each such page is copied for the child
        gc.freeze()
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
                pid, status, usage = os.wait4(-1, os.WNOHANG)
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
            # what Snakemake's benchmark: files of a forked job cannot count (they measure its command)
            self.say(f"job {pid} ended: {f'killed by signal {-code}' if code < 0 else f'exit {code}'}; "
                     f"{usage.ru_utime + usage.ru_stime:.1f} CPU-s, {usage.ru_maxrss / 1024:.0f} MiB at most")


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


def _gone(conn: socket.socket) -> bool:
    """Whether a job's command has closed its end (it sends nothing after its request)."""
    try:
        return conn.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT) == b""
    except BlockingIOError:
        return False
    except OSError:
        return True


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


class Servers:
    """The servers started by :func:`start`; :meth:`stop` ends them and their jobs' children."""

    def __init__(self, processes: list[subprocess.Popen], folder: str):
        self.processes, self.folder = processes, folder

    def stop(self) -> None:
        if os.environ.get(ENV) == self.folder:
            del os.environ[ENV]
        for p in self.processes:
            if p.poll() is None:
                p.terminate()
        for p in self.processes:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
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


def socket_path(folder: str, threads: int | str) -> str:
    """The socket in a run's folder (:func:`start`) of the server for jobs of ``threads`` threads (their
    ``OMP_NUM_THREADS``; empty: unset)."""
    return os.path.join(folder, f"threads-{threads or 'default'}.socket")


def start(threads: Iterable[int], log: Path, torch: Iterable[int] | None = None) -> Servers:
    """Start a server for this process's jobs of each thread count in ``threads``: each in the
    environment Snakemake gives a job of that many threads (what its imports read), its socket made
    here, listening before any job can look for it, and its lines appended to ``log``. The servers of
    the thread counts in ``torch`` (None: all) import :data:`FIRST` before any job comes; the others
    import only each stage's app as its first job comes. ``$EEGEXP_PREFORK`` is set to their folder,
    where a job finds the server of its threads. They end with this process if :meth:`Servers.stop` is
    not called."""
    remove_stale_folders(Path(tempfile.gettempdir()))
    folder = tempfile.mkdtemp(prefix=FOLDER.format(pid=os.getpid()))  # the user's own (mode 700)
    log.parent.mkdir(parents=True, exist_ok=True)
    processes = []
    threads = sorted(set(threads))
    warm = set(threads if torch is None else torch)
    with open(log, "a") as out:
        for n in threads:
            path = socket_path(folder, n)
            with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as listener:
                listener.bind(path)
                listener.listen(64)
                env = {**os.environ, **{v: str(n) for v in THREAD_VARS}}
                processes.append(subprocess.Popen(
                    [sys.executable, "-m", "eegexp.prefork", "--serve", path, "--fd", str(listener.fileno()),
                     "--parent", str(os.getpid()), "--preload", ",".join(FIRST if n in warm else ())],
                    env=env, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                    pass_fds=[listener.fileno()]))
    os.environ[ENV] = folder
    return Servers(processes, folder)


if __name__ == "__main__":
    main()
