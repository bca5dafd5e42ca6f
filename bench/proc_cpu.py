"""Where a run's CPU goes, process by process: every Python process of the run (the test workers, Snakemake,
each stage job, SLURM's jobs) records its own CPU seconds at exit (bench/proc_cpu_site/sitecustomize.py),
and this sums them by what the process was.

    EEGEXP_PROC_CPU=$PWD/results/bench/proc_cpu.jsonl PYTHONPATH=$PWD/bench/proc_cpu_site make test
    .venv/bin/python bench/proc_cpu.py [results/bench/proc_cpu.jsonl]

A process's own CPU (user and system) excludes its children's; a process killed by a signal is missing.
"""

from __future__ import annotations

import json
import sys
from collections import defaultdict
from pathlib import Path

OUT = Path(__file__).resolve().parents[1] / "results" / "bench" / "proc_cpu.jsonl"


def kind(row: dict) -> str:
    """What the process was: ``eegexp <stage>``, snakemake (a run, or a SLURM job's own snakemake), a test
    worker, or the script it ran."""
    argv = row.get("orig_argv") or row["argv"]
    args = argv[1:]
    if args[:2] == ["-m", "eegexp"] and len(args) > 2:
        return f"eegexp {args[2]}"
    if args[:1] == ["-m"] and len(args) > 1:
        mod = args[1]
        if "snakemake" in mod:
            return "snakemake"
        if mod == "pytest" or "xdist" in " ".join(args):
            return "pytest"
        return f"-m {mod}"
    if args[:1] == ["-c"]:
        code = " ".join(args[1:])
        return "pytest worker" if "execnet" in code or "xdist" in code else "python -c"
    if args:
        name = Path(args[0]).name
        return "snakemake" if name == "snakemake" else name
    return "python"


def summarize(path: Path, top: int = 25) -> None:
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    by = defaultdict(lambda: [0, 0.0, 0.0])
    for r in rows:
        k = by[kind(r)]
        k[0] += 1
        k[1] += r["cpu"]
        k[2] += r["wall"]
    total = sum(r["cpu"] for r in rows)
    print(f"{len(rows)} processes, {total:.0f} CPU-s of their own (user and system)\n")
    print(f"{'what':40s} {'n':>4s} {'CPU-s':>8s} {'per process':>12s}")
    for name, (n, cpu, _) in sorted(by.items(), key=lambda kv: -kv[1][1])[:top]:
        print(f"{name:40s} {n:4d} {cpu:8.1f} {cpu / n:12.2f}")


if __name__ == "__main__":
    summarize(Path(sys.argv[1]) if len(sys.argv) > 1 else OUT)
