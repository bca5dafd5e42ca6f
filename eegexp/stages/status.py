"""Where a study stands, from its files alone: ``eegexp status results/E`` (or an experiment name), also for
a study running elsewhere (a SLURM cluster writing to a shared disk). ``--watch S`` shows it again every S
seconds until every output is there (in a terminal the screen is redrawn; elsewhere, a block each time and
no control characters).

For each rule of the DAG: done (its outputs are there), running (its log is there, its outputs not yet; the
last progress line of the log shown), failed (its log ends in an error) or waiting; the captures' frames of
their plan, the trainings' epochs of ``train.epochs``.

:class:`ConsoleProgress` shows the running jobs' progress on the console of ``snakemake`` itself (the Snakefile
starts it where its standard error is a terminal; ``EEGEXP_PROGRESS`` sets how often, 0 turns it off)."""

from __future__ import annotations

import argparse
import os
import re
import sys
import threading
import time
from pathlib import Path

from ..artifacts.layout import Layout, run_name
from ..artifacts.report import read_study_config
from ..artifacts.runs import read_history
from ..core.errors import ArtifactError, EegexpError

_BAR = re.compile(r"\d+/\d+ \[")  # a tqdm bar's "12/30 [00:03<00:04, ..."


def _last_lines(log: Path) -> tuple[str, str]:
    """A log's last line, and the last update of its progress bar where one follows the last line that is
    not one (tqdm rewrites its line with carriage returns; a warning's lines may come after it), else the
    last line; each cut to 100 characters."""
    try:
        with log.open("rb") as f:
            f.seek(max(0, log.stat().st_size - 4096))
            tail = f.read().decode("utf-8", "replace")
    except OSError:
        return "", ""
    parts = [p.strip() for p in tail.replace("\r", "\n").split("\n") if p.strip()]
    last = parts[-1] if parts else ""
    bar = next((p for p in reversed(parts) if _BAR.search(p)), last)
    return tuple(x if len(x) <= 100 else x[:97] + "..." for x in (last, bar))


def _failed(line: str) -> bool:
    return ": error: " in line or line.startswith(("Traceback", "Error", "Killed")) or "Error:" in line


def job_state(outputs: list[Path], log: Path) -> tuple[str, str]:
    """(done | running | failed | waiting, the log's last line) of one job."""
    if all(p.exists() for p in outputs):
        return "done", ""
    if not log.exists():
        return "waiting", ""
    last, bar = _last_lines(log)
    return ("failed", last) if _failed(last) else ("running", bar)


def study_jobs(root: Path, cfg: dict) -> list[dict]:
    """Every job of the study's DAG as its files show it: rule, key, state, the detail (frames, epochs, the
    log's last line)."""
    L = Layout(root)
    sessions = cfg.get("capture", {}).get("sessions", {})
    jobs = []

    def add(rule, key, outputs, detail="", **counts):
        state, line = job_state(outputs, L.log(rule, key))
        jobs.append({"rule": rule, "key": key, "state": state, "bare": detail, **counts,
                     "detail": detail if state != "running" or not line else f"{detail}; {line}" if detail else line})

    for s in ("calib", "train", "test"):
        c = L.capture(s)
        n = (sessions.get(s) or {}).get("n_frames")
        got = len(list(c.frames_dir.glob("*_depth.png"))) if c.frames_dir.is_dir() else 0
        add("capture", s, [c.frames_csv, c.camera_json], f"{got} of {n} frames" if n else f"{got} frames",
            frames=got, planned=n)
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


PROGRESS_ENV = "EEGEXP_PROGRESS"
PROGRESS_EVERY_S = 10.0


def progress_every(environ: dict, terminal: bool) -> float | None:
    """How often (s) a ``snakemake`` run shows its jobs' progress: ``EEGEXP_PROGRESS`` seconds (0: never),
    else every 10 s where its console is a terminal and never elsewhere (CI, a cluster job's log: its jobs'
    own logs hold their progress)."""
    raw = environ.get(PROGRESS_ENV, "").strip()
    if not raw:
        return PROGRESS_EVERY_S if terminal else None
    try:
        every = float(raw)
    except ValueError:
        raise ArtifactError(f"{PROGRESS_ENV}={raw!r}: not a number of seconds (0: no progress on the console)") from None
    if every < 0:
        raise ArtifactError(f"{PROGRESS_ENV}={raw!r}: a number of seconds >= 0 (0: no progress on the console)")
    return every or None


def running_block(root: Path, cfg: dict, since: float, seen: dict | None = None) -> str | None:
    """The jobs running now, one line each with its progress (a training's epoch with its progress bar's last
    update: its step, loss and time left; the frames a capture has written of its plan, with their rate and
    the time left where ``seen`` has watched it before), under a line of counts; None where none runs. A job
    counts as running where its log has been written since ``since`` (a time.time()) and its outputs are not
    all there: a log left by an earlier, interrupted run does not. ``seen``: (time, frames) of each capture
    when first watched, kept across calls (a capture writes its bar to its log only every 10 s)."""
    jobs = study_jobs(root, cfg)
    L = Layout(root)

    def fresh(j):
        log = L.log(j["rule"], j["key"])
        try:
            return log.stat().st_mtime >= since
        except OSError:
            return False

    running = [j for j in jobs if j["state"] == "running" and fresh(j)]
    if not running:
        return None
    done = sum(j["state"] == "done" for j in jobs)
    lines = [f"eegexp: {done} of {len(jobs)} jobs done, {len(running)} running"]
    now = time.monotonic()
    for j in running:
        name = f"{j['rule']} {j['key']}" if j["key"] else j["rule"]
        detail = j["detail"]
        if j["rule"] == "capture" and seen is not None:
            t0, n0 = seen.setdefault(name, (now, j["frames"]))
            detail = j["bare"]
            if j["frames"] > n0 and now > t0:
                rate = (j["frames"] - n0) / (now - t0)
                detail += f", {rate:.1f} frame/s"
                if j["planned"]:
                    detail += f", about {max(0, j['planned'] - j['frames']) / rate:.0f} s left"
        lines.append(f"  {name:<36} {detail}".rstrip())
    return "\n".join(lines)


class ConsoleProgress(threading.Thread):
    """Every ``every_s`` seconds, the study's running jobs (:func:`running_block`) written to ``stream``
    where they changed: a plain block of lines, no control characters, between Snakemake's own lines. A
    daemon thread: it never keeps the run from ending; :meth:`stop` ends it at once."""

    def __init__(self, root: Path, cfg: dict, every_s: float, stream=None):
        super().__init__(name="eegexp progress", daemon=True)
        self.root, self.cfg, self.every_s = Path(root), cfg, float(every_s)
        self.stream = stream if stream is not None else sys.stderr
        self.since = time.time()
        self._halt = threading.Event()
        self.looks = self.shown = 0  # how often it looked at the study, and showed a block
        self.seen: dict = {}  # each capture's (time, frames) when first watched

    def run(self) -> None:
        last = None
        while not self._halt.wait(self.every_s):
            self.looks += 1
            try:
                text = running_block(self.root, self.cfg, self.since, self.seen)
            except (OSError, ArtifactError):  # a file being written as it is read: the next look sees it
                continue
            if text and text != last:
                print(text, file=self.stream, flush=True)
                self.shown += 1
            last = text

    def stop(self) -> None:
        self._halt.set()


STATUS_KEYS = ("experiment_name", "capture.sessions", "grid", "train.epochs", "tracking", "localize.sessions")


def status_config(cfg) -> dict:
    """What :func:`study_jobs` reads of a composed config (a DictConfig, unresolved, as the workflow holds it),
    resolved, as a plain mapping (the whole tree does not resolve outside a stage: its ``out_dir`` names the
    stage's job)."""
    from omegaconf import OmegaConf

    if not OmegaConf.is_config(cfg):
        return cfg
    out: dict = {}
    for key in STATUS_KEYS:
        node = OmegaConf.select(cfg, key)
        value = OmegaConf.to_container(node, resolve=True) if OmegaConf.is_config(node) else node
        *parents, last = key.split(".")
        d = out
        for k in parents:
            d = d.setdefault(k, {})
        d[last] = value
    return out


def follow_in_background(root: Path, cfg) -> ConsoleProgress | None:
    """The Snakefile's start: :class:`ConsoleProgress` of the study at ``root`` (its composed config ``cfg``,
    a DictConfig or a mapping) on standard error, started where :func:`progress_every` says so."""
    every = progress_every(dict(os.environ), sys.stderr.isatty())
    if every is None:
        return None
    t = ConsoleProgress(root, status_config(cfg), every)
    t.start()
    return t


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
