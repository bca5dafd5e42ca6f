"""The time of a whole study's DAG from an empty results folder (``make demo``'s snakemake), and where it
goes: each rule's wall and CPU seconds, summed over its jobs (Snakemake's ``benchmark:`` files).

    python bench/bench_dag.py --results R                          # this checkout, experiment=tiny under R
    python bench/bench_dag.py --results R --other ../old --other-results R0 [--other-python ../old/.venv/bin/python]
    python bench/bench_dag.py --results R --without-prefork        # this checkout, its jobs forked or not

``--without-prefork`` runs this checkout a second time in turns with ``EEGEXP_PREFORK=0``: every job a
process of its own, none forked from the run's warm process (eegexp/prefork.py), into ``R-noprefork``.
A forked job's ``benchmark:`` file counts its command's CPU, not its own, so the per-rule CPU of such a
run is low; the CPU column of the whole DAG (Snakemake and every process it waited for, the forked
jobs through their server) is the one to compare.

With ``--other`` the two checkouts run in turns (``--rounds`` each, the order reversed every other
round), each into its own results folder, so a machine that slows down for a while slows both; the table gives the medians and their ratio.
Each round deletes the study first: it measures a first run, not a rebuild (bench_report.py does that).
"""

from __future__ import annotations

import os
import resource
import shutil
import statistics
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

from common import RESULTS, report, two_checkouts  # bench/common.py (the scripts run from bench/)


def children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run_dag(checkout: Path, results: Path, experiment: str, python: str,
            env: dict | None = None) -> tuple[float, float, dict[str, tuple[float, float]]]:
    """One run of the DAG: its wall and CPU seconds (Snakemake's and every process it waited for), and
    per rule (wall, CPU) seconds summed over the jobs."""
    study = results / experiment
    shutil.rmtree(study, ignore_errors=True)
    cmd = [python, "-m", "snakemake", "--cores", "2", "-q", "--config", f"experiment={experiment}",
           f"paths={{results: {results}}}"]
    t0, c0 = time.perf_counter(), children_cpu()
    r = subprocess.run(cmd, cwd=checkout, capture_output=True, text=True, env=env)
    wall, cpu = time.perf_counter() - t0, children_cpu() - c0
    if r.returncode:
        sys.exit(f"{checkout}: the DAG failed:\n{r.stderr[-3000:]}")
    rules: dict[str, list[float]] = defaultdict(lambda: [0.0, 0.0])
    for tsv in sorted((study / "benchmarks").glob("*.tsv")):
        lines = tsv.read_text().splitlines()
        row = dict(zip(lines[0].split("\t"), lines[-1].split("\t")))  # the header, the job's last run
        rule = tsv.name.split(".")[0]
        rules[rule][0] += float(row["s"])
        rules[rule][1] += float(row["cpu_time"])
    return wall, cpu, {k: (v[0], v[1]) for k, v in rules.items()}


def main() -> None:
    def more(ap):
        ap.add_argument("--without-prefork", action="store_true",
                        help="also this checkout with EEGEXP_PREFORK=0, in turns (into R-noprefork)")

    a, versions = two_checkouts(__doc__, rounds=1, out=RESULTS / "dag.json", more_args=more)
    envs = {k: None for k in versions}
    if a.without_prefork:
        checkout, results, python = versions["this"]
        versions["no prefork"] = (checkout, results.with_name(results.name + "-noprefork"), python)
        envs["no prefork"] = {**os.environ, "EEGEXP_PREFORK": "0"}
    walls: dict[str, list[float]] = {k: [] for k in versions}
    cpus: dict[str, list[float]] = {k: [] for k in versions}
    rules: dict[str, dict[str, tuple[float, float]]] = {}
    for i in range(a.rounds):
        order = list(versions.items())
        for name, (checkout, results, python) in order if i % 2 == 0 else order[::-1]:  # ABBA: a drift hits both
            wall, cpu, rules[name] = run_dag(checkout, results, a.experiment, python, envs[name])
            walls[name].append(wall)
            cpus[name].append(cpu)
            print(f"round {i + 1}: {name:10s} {wall:6.1f} s, {cpu:6.1f} CPU-s", flush=True)
    med = {k: statistics.median(v) for k, v in walls.items()}
    med_cpu = {k: statistics.median(v) for k, v in cpus.items()}
    names = sorted({r for v in rules.values() for r in v}, key=lambda r: -rules["this"].get(r, (0, 0))[1])
    print(f"\n| rule | {' | '.join(f'{v}: wall / CPU (s)' for v in versions)} |\n|---|{'---|' * len(versions)}")
    for r in names:
        print(f"| {r} | " + " | ".join(f"{rules[v].get(r, (0, 0))[0]:.1f} / {rules[v].get(r, (0, 0))[1]:.1f}"
                                        for v in versions) + " |")
    print("| the DAG, wall | " + " | ".join(f"{med[v]:.1f}" for v in versions) + " |")
    print("| the DAG, CPU (every process) | " + " | ".join(f"{med_cpu[v]:.1f}" for v in versions) + " |")
    for other in ("other", "no prefork"):
        if other in med:
            print(f"\nthis / {other}: wall {med['this'] / med[other]:.2f}, CPU {med_cpu['this'] / med_cpu[other]:.2f}")
    report([{"version": v, "checkout": str(versions[v][0]), "rounds": a.rounds, "dag_s": round(med[v], 1),
             "cpu_s": round(med_cpu[v], 1), "rules_cpu_s": round(sum(c for _, c in rules[v].values()), 1)}
            for v in versions], a.out)


if __name__ == "__main__":
    main()
