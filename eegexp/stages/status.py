"""Where a study stands, from its files alone: ``eegexp status results/E`` (or an experiment name), also for
a study running elsewhere (a SLURM cluster writing to a shared disk). ``--watch S`` shows it again every S
seconds until every output is there (in a terminal the screen is redrawn; elsewhere, a block each time and
no control characters).

For each rule of the DAG: done (its outputs are there), running (its log is there, its outputs not yet; the
last progress line of the log shown), failed (its log ends in an error) or waiting; the captures' frames of
their plan, the trainings' epochs of ``train.epochs``."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from ..artifacts.layout import Layout, run_name
from ..artifacts.report import read_study_config
from ..artifacts.runs import read_history
from ..core.errors import ArtifactError, EegexpError


def _last_line(log: Path) -> str:
    """A log's last line as a person would see it: the last update of a progress bar (tqdm rewrites its line
    with carriage returns), cut to 100 characters."""
    try:
        with log.open("rb") as f:
            f.seek(max(0, log.stat().st_size - 4096))
            tail = f.read().decode("utf-8", "replace")
    except OSError:
        return ""
    parts = [p.strip() for p in tail.replace("\r", "\n").split("\n") if p.strip()]
    line = parts[-1] if parts else ""
    return line if len(line) <= 100 else line[:97] + "..."


def _failed(line: str) -> bool:
    return ": error: " in line or line.startswith(("Traceback", "Error", "Killed")) or "Error:" in line


def job_state(outputs: list[Path], log: Path) -> tuple[str, str]:
    """(done | running | failed | waiting, the log's last line) of one job."""
    if all(p.exists() for p in outputs):
        return "done", ""
    if not log.exists():
        return "waiting", ""
    line = _last_line(log)
    return ("failed" if _failed(line) else "running"), line


def study_jobs(root: Path, cfg: dict) -> list[dict]:
    """Every job of the study's DAG as its files show it: rule, key, state, the detail (frames, epochs, the
    log's last line)."""
    L = Layout(root)
    sessions = cfg.get("capture", {}).get("sessions", {})
    jobs = []

    def add(rule, key, outputs, detail=""):
        state, line = job_state(outputs, L.log(rule, key))
        jobs.append({"rule": rule, "key": key, "state": state, "detail": detail if state != "running" or not line
                     else f"{detail}; {line}" if detail else line})

    for s in ("calib", "train", "test"):
        c = L.capture(s)
        n = (sessions.get(s) or {}).get("n_frames")
        got = len(list(c.frames_dir.glob("*_depth.png"))) if c.frames_dir.is_dir() else 0
        add("capture", s, [c.frames_csv, c.camera_json], f"{got} of {n} frames" if n else f"{got} frames")
    add("calibrate", None, [L.calibration.handeye, L.calibration.report])
    add("annotate", None, [L.reference])
    add("manual", None, [L.manual])
    for s in ("train", "test"):
        add("labels", s, [L.labels(s)])
    add("label_quality", None, [L.label_quality])
    for s in ("train", "test"):
        add("dataset", s, [L.dataset(s).meta])
    grid = cfg.get("grid", {})
    epochs = (cfg.get("train") or {}).get("epochs")
    for r in [run_name(a, m, t) for a in grid.get("archs", []) for m in grid.get("modalities", [])
              for t in grid.get("targets", [])]:
        run = L.run(r)
        done = _rows(run.history)
        add("train", r, [run.model, run.history, run.summary], f"epoch {done} of {epochs}" if done is not None else "")
        add("evaluate", r, [run.metrics, run.predictions])
    add("report", None, [L.report.file("table1.md")])
    tracking = cfg.get("tracking") or {}
    if tracking.get("mlflow") or tracking.get("tensorboard"):
        add("track", None, [L.tracking.runs])
    for s in (cfg.get("localize") or {}).get("sessions") or []:
        add("localize", s, [L.localize(s).summary])
    return jobs


def _rows(history: Path) -> int | None:
    """The epochs a training has written to its history.csv (None: none yet)."""
    return len(read_history(history)) if history.exists() else None


def render(root: Path, cfg: dict, jobs: list[dict]) -> str:
    counts = {s: sum(j["state"] == s for j in jobs) for s in ("done", "running", "failed", "waiting")}
    head = (f"study {root} (experiment {cfg.get('experiment_name', '?')}): {counts['done']} of {len(jobs)} jobs done, "
            f"{counts['running']} running, {counts['failed']} failed, {counts['waiting']} waiting")
    lines = [head]
    for rule in dict.fromkeys(j["rule"] for j in jobs):
        mine = [j for j in jobs if j["rule"] == rule]
        if all(j["state"] == "done" for j in mine) and rule not in ("capture",):
            lines.append(f"  {rule:<13} done" + (f" ({len(mine)})" if len(mine) > 1 else ""))
            continue
        for j in mine:
            name = f"{rule} {j['key']}" if j["key"] else rule
            lines.append(f"  {name:<36} {j['state']:<8} {j['detail']}".rstrip())
    return "\n".join(lines)


def status(study: str) -> tuple[str, bool]:
    """The study's status as text, and whether every job is done."""
    root = Path(study) if Path(study).is_dir() else Path("results", study)
    if not root.is_dir():
        raise ArtifactError(f"{study}: no such study folder (nor results/{study})")
    cfg = read_study_config(root)
    jobs = study_jobs(root, cfg)
    return render(root, cfg, jobs), all(j["state"] == "done" for j in jobs)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="eegexp status", description=__doc__.split("\n\n")[0])
    p.add_argument("study", help="a study folder (results/E) or an experiment name")
    p.add_argument("--watch", type=float, metavar="S", help="show it again every S seconds until all is done")
    args = p.parse_args(sys.argv[1:] if argv is None else argv)
    tty = sys.stdout.isatty()
    try:
        while True:
            text, done = status(args.study)
            print(("\x1b[H\x1b[J" if tty and args.watch else "") + text, flush=True)
            if not args.watch or done:
                break
            time.sleep(args.watch)
            if not tty:
                print()
    except EegexpError as e:
        print(f"eegexp status: error: {e}", file=sys.stderr)
        sys.exit(1)
    except KeyboardInterrupt:
        pass


if __name__ == "__main__":
    main()
