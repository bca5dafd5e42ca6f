"""A study killed anywhere, the way a power cut or the OOM killer kills it: SIGKILL to Snakemake and every
job at once, at moments chosen to fall inside the capture, the labels, a training and an evaluation. Each
time it is finished the way Snakemake's own message says (``--unlock``, then ``--rerun-incomplete``), and
the finished study is compared, file by file, with the shared study, which ran undisturbed with the same
config: byte-identical, weights and predictions included.

What may differ, and why (nothing else): ``logs/`` and ``benchmarks/`` (a job's own record of its run,
and a killed job's log is that of its rerun), ``.hydra/`` (the command line and the folders of each
invocation), ``tracking/`` (an MLflow store: its run ids are drawn at random, its times are the
logging's), the measured times (the latency columns and ``seconds`` entries), which no two runs share,
and a checkpoint's ``fingerprint`` (a hash of the training's config, which names the results folder).
The results folder's own path appears in some files; it is replaced before comparing. The montage
(``localize/``) is compared number by number, to a nanometre (1e-6 mm, or 1e-7 relative): Open3D's ICP adds
its threads' partial sums in the order they finish, so two undisturbed runs differ there by up to 4e-9 mm
(2e-9 relative; ``test_two_undisturbed_montages_differ_only_in_the_last_digits``).

Run by ``make test-all`` (marked slow: 5-8 minutes on 2 cores, the shared trained study besides).
"""

import json
import os
import re
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from tests.helpers import ROOT, STUDY_OVERRIDES, snakemake_config

# it runs Snakemake with its lock in the checkout (as a user does): apart from the test that edits the
# checkout's code (test_snakemake), which would change the code this study is made with
pytestmark = [pytest.mark.e2e, pytest.mark.slow, pytest.mark.xdist_group("checkout")]

CLK_TCK = os.sysconf("SC_CLK_TCK")
SKIP_DIRS = {"logs", "benchmarks", ".hydra", "tracking"}
TIMED = {"latency_ms", "speedup_vs_torch", "setup_s", "seconds", "fingerprint"}  # measured times; the config's hash
NUMBER = re.compile(rb"-?\d+\.\d+(?:[eE][-+]?\d+)?")


def snakemake_cmd(*args) -> list[str]:
    import sys

    return [sys.executable, "-m", "snakemake", *args]


def group_processes(pgid: int) -> list[tuple[int, str, float]]:
    """The live processes of the process group ``pgid`` (not the zombies of killed ones, which are gone
    but for their exit status): pid, command line, CPU seconds so far."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            fields = stat[stat.rindex(")") + 2:].split()
            if int(fields[2]) != pgid or fields[0] in ("Z", "X"):
                continue
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            out.append((int(d.name), cmd, (int(fields[11]) + int(fields[12])) / CLK_TCK))
        except (OSError, ValueError, IndexError):
            continue  # ended meanwhile
    return out


def forked_processes(log: Path) -> list[tuple[int, str, float]]:
    """The live jobs that the study's prefork server (eegexp/prefork.py) forked, which are its children
    and each a process group of its own, not Snakemake's, from the server's log (``logs/prefork.log``):
    pid, the job's command line as ``python -m eegexp <stage> ...``, CPU seconds so far."""
    text = log_text(log)
    servers = set(re.findall(r"serving at \S+ \(pid (\d+)\)", text))
    out = []
    for pid, argv in re.findall(r"job (\d+): (.*)", text):
        try:
            stat = Path(f"/proc/{pid}/stat").read_text()
        except OSError:
            continue  # ended
        fields = stat[stat.rindex(")") + 2:].split()
        if fields[1] in servers and fields[0] not in ("Z", "X"):  # its parent a server: not a pid used again
            out.append((int(pid), f"python -m eegexp {argv}", (int(fields[11]) + int(fields[12])) / CLK_TCK))
    return out


def is_live(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2:].split()[0] not in ("Z", "X")


def stage_cpu(pgid: int, stage: str, root: Path) -> float:
    """The most CPU seconds any running job of ``stage`` has used: a process of Snakemake's group
    (``python -m eegexp.prefork <stage>``, the job's command, which runs it unless the server forks it)
    or a child of the study's prefork server."""
    jobs = group_processes(pgid) + forked_processes(root / "logs" / "prefork.log")
    return max((cpu for _, cmd, cpu in jobs if re.search(rf" -m eegexp(\.prefork)? {stage} ", cmd)), default=0.0)


def log_text(path: Path) -> str:
    try:
        return path.read_text(errors="replace")
    except OSError:
        return ""


def last_epoch(runs: Path) -> int:
    """The most finished epochs of any training under way (its last.pt), 0 before any."""
    best = 0
    for p in runs.glob("*/last.pt"):
        try:
            best = max(best, int(torch.load(p, weights_only=True)["epoch"]))
        except Exception:  # noqa: BLE001  (being written: the next look reads it)
            continue
    return best


def job_name(cmd: str) -> str:
    """A stage job's command line, short: the stage and the values that name the job."""
    words = cmd.split()
    stage = words[next(i for i, w in enumerate(words) if w in ("eegexp", "eegexp.prefork")) + 1]
    keys = ("session=", "model=", "modality=", "target=")
    return " ".join([stage, *(w for w in words if w.startswith(keys))])


def kill_when(args: list[str], moment, what: str, root: Path, guard_s: float = 900.0) -> str:
    """Start Snakemake (``args``) in a process group of its own; once ``moment(pgid)`` holds, SIGKILL the
    whole group at once: the jobs that the study's prefork server forked, each a group of its own, die
    with the server. Returns what the running jobs were, from their command lines."""
    proc = subprocess.Popen(snakemake_cmd(*args), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    give_up = time.monotonic() + guard_s
    try:
        while not moment(proc.pid):
            assert proc.poll() is None, f"the study ended (exit {proc.returncode}) before {what}"
            assert time.monotonic() < give_up, f"no {what} after {guard_s:g} s"
            time.sleep(0.05)
        forked = forked_processes(root / "logs" / "prefork.log")
        running = sorted({job_name(cmd) for _, cmd, _ in group_processes(proc.pid) + forked
                          if re.search(r" -m eegexp(\.prefork)? (?!--serve)", cmd) and "python" in cmd.split()[0]})
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    alive = lambda: group_processes(proc.pid) + [pid for pid, _, _ in forked if is_live(pid)]  # noqa: E731
    while alive():  # a killed process is gone once the kernel has torn it down
        assert time.monotonic() < give_up, f"killed jobs still running: {alive()}"
        time.sleep(0.05)
    return "; ".join(running)


def comparable(path: Path, root: Path):
    """A file's content as the comparison sees it: the results folder's path replaced, and the measured
    times taken out of the tables, JSON files and checkpoints that hold them (a checkpoint's tensors as
    their bytes)."""
    data = path.read_bytes().replace(str(root).encode(), b"<results>")
    if path.suffix == ".csv" and any(t.encode() in data.split(b"\n", 1)[0] for t in TIMED):
        df = pd.read_csv(path)
        return df.drop(columns=[c for c in df.columns if c in TIMED]).to_csv(index=False)
    if path.suffix == ".json" and any(f'"{t}"'.encode() in data for t in TIMED):
        return drop_times(json.loads(data))
    if path.suffix == ".pt":
        return drop_times(torch.load(path, weights_only=False, map_location="cpu"), str(root))
    return data


def close_numbers(a: bytes, b: bytes, rtol: float = 1e-7, atol: float = 1e-6) -> bool:
    """The same text but for its decimal numbers, which agree to ``atol`` or ``rtol`` (a binary file: its
    MNE digitization points, in metres, to ``atol`` mm)."""
    if b"\0" in a[:4096]:  # -dig.fif
        return a == b or fif_points_close(a, b, rtol, atol * 1e-3)
    if NUMBER.sub(b"#", a) != NUMBER.sub(b"#", b):
        return False
    x, y = (np.array([float(v) for v in NUMBER.findall(t)]) for t in (a, b))
    return x.shape == y.shape and bool(np.allclose(x, y, rtol=rtol, atol=atol))


def fif_points_close(a: bytes, b: bytes, rtol: float, atol: float) -> bool:
    import tempfile

    import mne

    pts = []
    with tempfile.TemporaryDirectory() as d:
        for i, data in enumerate((a, b)):
            f = Path(d) / f"{i}-dig.fif"
            f.write_bytes(data)
            pts.append(np.array([p["r"] for p in mne.channels.read_dig_fif(f).dig]))
    return pts[0].shape == pts[1].shape and bool(np.allclose(pts[0], pts[1], rtol=rtol, atol=atol))


def drop_times(obj, root: str = ""):
    """``obj`` without the keys of measured times, its tensors as bytes, ``root`` written as <results>."""
    if isinstance(obj, dict):
        return {k: drop_times(v, root) for k, v in obj.items() if k not in TIMED}
    if isinstance(obj, (list, tuple)):
        return [drop_times(v, root) for v in obj]
    if isinstance(obj, str):
        return obj.replace(root, "<results>") if root else obj
    if isinstance(obj, torch.Tensor):
        return (str(obj.dtype), tuple(obj.shape), obj.detach().contiguous().view(-1).view(torch.uint8).numpy().tobytes()
                if obj.numel() else b"")
    return obj


def artifacts(root: Path) -> dict[Path, Path]:
    return {p.relative_to(root): p for p in sorted(root.rglob("*"))
            if p.is_file() and not SKIP_DIRS & set(p.relative_to(root).parts)}


def test_a_study_killed_anywhere_is_finished_as_an_undisturbed_run_makes_it(trained_study, tmp_path):
    ref, _ = trained_study
    results = tmp_path / "killed"
    root = results / "tiny"
    config = ["--config", f"paths={{results: {results}}}", *snakemake_config(STUDY_OVERRIDES)]
    run = ["--cores", "2", *config]

    moments = [
        ("during the capture of the training frames", lambda g: len(list((root / "capture" / "train" / "frames").glob(
            "*_depth.png"))) >= 4 and stage_cpu(g, "capture", root) > 0),
        ("during the labels, as they are computed", lambda g: "labels train:" in log_text(root / "logs" / "labels.train.log")
         and stage_cpu(g, "labels", root) > 0),
        ("during a training, after its first epoch", lambda g: last_epoch(root / "runs") >= 1 and stage_cpu(g, "train", root) > 0),
        ("during an evaluation", lambda g: stage_cpu(g, "evaluate", root) >= 2.0),  # imports begun (5-6 CPU-s on AVX2)
    ]
    seen = []
    for i, (what, moment) in enumerate(moments):
        args = run if i == 0 else [*run, "--rerun-incomplete"]
        seen.append(f"{what}: {kill_when(args, moment, what, root)}")
        if i == 0:  # what a user sees after the kill, and then does as it says: the capture's images
            # (a declared folder, part-written) are incomplete, and the folder is locked
            r = subprocess.run(snakemake_cmd(*run), cwd=ROOT, capture_output=True, text=True)
            said = r.stderr + r.stdout
            assert r.returncode != 0 and "--rerun-incomplete" in said and "capture/train/frames" in said, said[-2000:]
            r = subprocess.run(snakemake_cmd(*run, "--rerun-incomplete"), cwd=ROOT, capture_output=True, text=True)
            assert r.returncode != 0 and "--unlock" in r.stderr + r.stdout, r.stderr[-2000:]
        r = subprocess.run(snakemake_cmd("--unlock", *config), cwd=ROOT, capture_output=True, text=True)
        assert r.returncode == 0, r.stderr[-2000:]
    r = subprocess.run(snakemake_cmd(*run, "--rerun-incomplete"), cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, "\n".join(seen) + "\n" + r.stderr[-3000:]

    a, b = artifacts(root), artifacts(ref)
    assert sorted(a) == sorted(b), (sorted(set(a) ^ set(b))[:20], seen)
    differ = []
    for rel in a:
        x, y = comparable(a[rel], results), comparable(b[rel], ref.parent)
        if rel.parts[0] == "localize" and isinstance(x, bytes) and isinstance(y, bytes):
            same = close_numbers(x, y)
        elif rel.parts[0] == "localize":
            same = close_numbers(json.dumps(x).encode(), json.dumps(y).encode())
        else:
            same = x == y
        if not same:
            differ.append(str(rel))
    assert not differ, f"{len(differ)} of {len(a)} artifacts differ from the undisturbed run's: {differ[:20]}\n" + "\n".join(seen)
    assert len(a) > 100, len(a)
    print("killed", *seen, sep="\n  ")


def test_two_undisturbed_montages_differ_only_in_the_last_digits(study, tmp_path):
    """Why the montage is compared to a nanometre, not byte for byte: the same localize twice, on the same
    labels, in one process, differs in the last digits (Open3D's ICP), and only there."""
    from eegexp.config.composition import compose
    from eegexp.stages.localize import run

    root, overrides = study
    out = []
    for i in range(2):
        cfg = compose([*overrides, "session=train", f"localize.input={root / 'capture' / 'train'}", "localize.source=labels",
                       f"localize.labels={root / 'labels' / 'train.parquet'}", f"out_dir={tmp_path / str(i)}"])
        run(cfg, progress=False)
        out.append((tmp_path / str(i) / "registration.csv").read_bytes())
    assert close_numbers(*out)
