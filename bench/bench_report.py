"""The wait for a report rebuild from cached artifacts: ``report/`` deleted, then ``snakemake`` (its
start included) until it exits; beside it, the report job's own seconds (its ``benchmark:`` file)
and the dry run that checks the plan first (what Snakemake's start and DAG cost, with no job).

    python bench/bench_report.py --results R            # this checkout, a study under R/tiny
    python bench/bench_report.py --results R --other ../old --other-results R0   # two versions in turns
    ... --other-python ../old/.venv/bin/python   # the other version in its own venv (its packages)

The study must be complete (``snakemake --cores 2 --config experiment=tiny "paths={results: R}"``):
a rebuild that plans any job but the report stops the bench. With ``--other``, the other checkout
(an older commit, say) rebuilds its own study in turns with this one, so a machine that slows down
for a while slows both; the table gives the medians and their ratio. A study for the other checkout,
without building it again: copy this one and give every file one time, newer than the other
checkout's code (``cp -a R R0 && find R0 -exec touch -d "$(date '+%F %T')" {} +``); a plain
``touch`` of each file in turn leaves some inputs newer than their outputs.
"""

from __future__ import annotations

import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

from common import RESULTS, report, two_checkouts  # bench/common.py (the scripts run from bench/)

HERE = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(HERE))
from tests.helpers import job_counts  # noqa: E402  (the dry run's job table, as the tests read it)


def rebuild(checkout: Path, results: Path, experiment: str, python: str) -> tuple[float, float, float]:
    """One rebuild: (wall seconds of snakemake, the report job's seconds, the dry run's wall seconds)."""
    study = results / experiment
    config = ["--config", f"experiment={experiment}", f"paths={{results: {results}}}"]
    cmd = [python, "-m", "snakemake", "--cores", "2", "-q", *config]
    shutil.rmtree(study / "report", ignore_errors=True)
    t0 = time.perf_counter()
    plan = subprocess.run([python, "-m", "snakemake", "-n", *config], cwd=checkout, capture_output=True, text=True)
    dry = time.perf_counter() - t0
    jobs = job_counts(plan.stdout) if plan.returncode == 0 and "Job stats:" in plan.stdout else {}
    if not jobs or jobs.keys() - {"report", "all"}:
        sys.exit(f"{checkout}: the study {study} is not complete; the rebuild would run {sorted(jobs)}:\n"
                 f"{plan.stdout[-2000:]}{plan.stderr[-2000:]}")
    t0 = time.perf_counter()
    r = subprocess.run(cmd, cwd=checkout, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode:
        sys.exit(f"{checkout}: the rebuild failed:\n{r.stderr[-3000:]}")
    bench = (study / "benchmarks" / "report.tsv").read_text().splitlines()
    return wall, float(bench[-1].split("\t")[0]), dry


def main() -> None:
    a, versions = two_checkouts(__doc__, rounds=5, out=RESULTS / "report_rebuild.json")
    times: dict[str, list[tuple[float, float, float]]] = {k: [] for k in versions}
    for i in range(a.rounds):
        for name, (checkout, results, python) in versions.items():
            times[name].append(rebuild(checkout, results, a.experiment, python))
            wall, job, dry = times[name][-1]
            print(f"round {i + 1}: {name:5s} rebuild {wall:5.2f} s, report job {job:5.2f} s, dry run {dry:5.2f} s",
                  flush=True)
    print(f"\n| version | checkout | rebuild, median of {a.rounds} (s) | report job, median (s) | dry run, median (s) |"
          "\n|---|---|---|---|---|")
    med = {k: tuple(statistics.median(t[i] for t in v) for i in range(3)) for k, v in times.items()}
    for name, (checkout, _, _) in versions.items():
        print(f"| {name} | {checkout} | {med[name][0]:.2f} | {med[name][1]:.2f} | {med[name][2]:.2f} |")
    if "other" in med:
        print(f"\nthis / other: rebuild {med['this'][0] / med['other'][0]:.2f}, "
              f"report job {med['this'][1] / med['other'][1]:.2f}, dry run {med['this'][2] / med['other'][2]:.2f}")
    report([{"version": name, "checkout": str(checkout), "rounds": a.rounds, "rebuild_s": round(med[name][0], 3),
             "report_job_s": round(med[name][1], 3), "dry_run_s": round(med[name][2], 3)}
            for name, (checkout, _, _) in versions.items()], a.out)


if __name__ == "__main__":
    main()
