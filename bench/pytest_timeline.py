"""Where ``make test``'s wall time goes: a pytest plugin that writes each test's start, end and worker
(pytest-xdist's), and a summary of the timeline it wrote.

    .venv/bin/python -m pytest -p bench.pytest_timeline -m "not slow" -n 2 --dist loadgroup   # writes results/bench/test_timeline.jsonl
    .venv/bin/python bench/pytest_timeline.py [results/bench/test_timeline.jsonl]

The summary: each worker's busy seconds and its end, the longest tests (setup, call and teardown
together: a test that waits for a shared fixture carries the wait), and the idle seconds of a worker
that finished before the other (what a better split of the tests could win). Run without test workers
(no ``-n``), it ranks the tests by the whole machine's CPU while each ran: what each costs with every
process it caused (Snakemake's forked runs, the SLURM cluster's jobs), the shared study in the first
test that asked for it.
"""

from __future__ import annotations

import json
import os
import resource
import sys
import time
from collections import defaultdict
from pathlib import Path

OUT = Path(__file__).resolve().parents[1] / "results" / "bench" / "test_timeline.jsonl"
_START: dict[str, tuple[float, float]] = {}
_WRITES = [True]  # not in xdist's controller, which hears of its workers' tests too


def pytest_configure(config):
    _WRITES[0] = hasattr(config, "workerinput") or not getattr(config.option, "numprocesses", None)


def _cpu() -> float:
    """This worker's CPU seconds so far, its own and its finished children's (the stage processes a test
    starts; the shared study's thread and its Snakemake land in whichever test runs beside them)."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def _machine_cpu() -> float:
    """The whole machine's busy CPU seconds so far (``/proc/stat``: user, nice, system, irq, softirq): in a
    run without test workers, a test's share with every process it caused (forked servers, SLURM's jobs)."""
    try:
        fields = Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:8]
    except OSError:
        return float("nan")
    user, nice, system, _idle, _iowait, irq, softirq = map(int, fields)
    return (user + nice + system + irq + softirq) / os.sysconf("SC_CLK_TCK")


def pytest_runtest_logstart(nodeid, location):
    _START[nodeid] = (time.time(), _cpu(), _machine_cpu())


def pytest_runtest_logfinish(nodeid, location):
    if not _WRITES[0]:
        return
    OUT.parent.mkdir(parents=True, exist_ok=True)
    start, cpu, machine = _START.pop(nodeid, (None, None, None))
    row = {"test": nodeid, "worker": os.environ.get("PYTEST_XDIST_WORKER", "main"), "start": start,
           "end": time.time(), "cpu": None if cpu is None else _cpu() - cpu,
           "machine_cpu": None if machine is None else _machine_cpu() - machine}
    with OUT.open("a") as f:  # one short line a write: the two workers' lines do not interleave
        f.write(json.dumps(row) + "\n")


def pytest_sessionstart(session):
    if not hasattr(session.config, "workerinput"):  # the controller: a new timeline
        OUT.unlink(missing_ok=True)
        OUT.parent.mkdir(parents=True, exist_ok=True)
        OUT.with_suffix(".start").write_text(str(time.time()))


def summarize(path: Path, top: int = 15) -> None:
    rows = [json.loads(line) for line in path.read_text().splitlines()]
    t0 = float(path.with_suffix(".start").read_text()) if path.with_suffix(".start").exists() else min(r["start"] for r in rows)
    by_worker = defaultdict(list)
    for r in rows:
        by_worker[r["worker"]].append(r)
    ends = {}
    for w, rs in sorted(by_worker.items()):
        busy = sum(r["end"] - r["start"] for r in rs)
        ends[w] = max(r["end"] for r in rs) - t0
        print(f"{w}: {len(rs)} tests, {busy:.0f} s in tests, last one ends at {ends[w]:.0f} s")
    if len(ends) > 1:
        print(f"idle at the end: {max(ends.values()) - min(ends.values()):.0f} s of the worker that ends first")
    # the machine's CPU is a test's own only where one test ran at a time (no test workers)
    serial = set(by_worker) == {"main"}
    col = "machine CPU-s" if serial else "CPU-s"

    def cpu(r):
        return (r.get("machine_cpu") if serial else r.get("cpu")) or 0.0

    key = (lambda r: -cpu(r)) if serial else (lambda r: r["start"] - r["end"])
    print(f"\nthe {top} {'costliest' if serial else 'longest'} (seconds, {col}, worker, from start):")
    for r in sorted(rows, key=key)[:top]:
        print(f"{r['end'] - r['start']:7.1f} {cpu(r):7.1f}  {r['worker']}  {r['start'] - t0:6.0f}  {r['test']}")
    files = defaultdict(lambda: [0.0, 0.0])
    for r in rows:
        f = files[r["test"].split("::")[0]]
        f[0] += r["end"] - r["start"]
        f[1] += cpu(r)
    what = "the whole machine's" if serial else "the worker's and the processes it waited for"
    print(f"\nper file (seconds, CPU-s of {what}):")
    for f, (s, c) in sorted(files.items(), key=lambda kv: -kv[1][int(serial)]):
        print(f"{s:7.1f} {c:7.1f}  {f}")


if __name__ == "__main__":
    summarize(Path(sys.argv[1]) if len(sys.argv) > 1 else OUT)
