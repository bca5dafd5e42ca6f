"""The annotation page under load: many clients at once against a real ``eegexp annotate-ui`` server, reads
and marks mixed, then the manual labels it wrote checked against what the clients sent.

    python bench/bench_annotate.py [--capture results/tiny/capture/test] [--clients 50] [--requests 5000]

Without ``--capture`` a session of ``--frames`` frames is captured on the simulator first. Each client owns
its own (frame, electrode) pairs, so the last action it sends on a pair is the one that must be in
``manual.csv``: a mark lost, doubled, or left from an earlier action is counted. Reported: requests
served per second, the median and 99th-percentile latency, the failed requests, the server's threads
before the load and at most during it (sampled from /proc; ``--max-threads`` of them handle
requests), the marks wrong, and whether the page and the session still answer afterwards.
"""

from __future__ import annotations

import argparse
import http.client
import json
import random
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
from common import RESULTS, report  # bench/common.py (the scripts run from bench/)

ROOT = Path(__file__).resolve().parents[1]
NAMES = ["Fz", "FC1", "FC2", "C3", "Cz", "C4", "CPz", "Pz"]  # conf/config.yaml's eeg_cap
READS = ["/api/session", "/api/frame/{f}", "/frame/{f}/color.png", "/frame/{f}/depth.u16", "/api/hints/{f}"]


def capture(out: Path, frames: int) -> Path:
    r = subprocess.run([sys.executable, "-m", "eegexp", "capture", "session=test", f"out_dir={out}",
                        f"capture.sessions.test.n_frames={frames}"], cwd=ROOT, capture_output=True, text=True)
    if r.returncode:
        sys.exit(f"the capture failed:\n{r.stderr[-2000:]}")
    return out


# ``eegexp annotate-ui`` with the server's thread bound set first
LAUNCH = ("import sys, eegexp.annotation.server as s; s.MAX_THREADS = int(sys.argv.pop(1)); "
          "from eegexp.stages.annotate_ui import main; main()")


def start_server(capture_dir: Path, out_dir: Path, max_threads: int) -> tuple[subprocess.Popen, int]:
    proc = subprocess.Popen([sys.executable, "-c", LAUNCH, str(max_threads), f"annotate_ui.capture_dir={capture_dir}",
                             "annotate_ui.mode=manual", f"out_dir={out_dir}"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    for line in proc.stdout:  # the server says where it listens once it does
        m = re.search(r"open http://127\.0\.0\.1:(\d+)/", line)
        if m:
            threading.Thread(target=proc.stdout.read, daemon=True).start()  # drain the rest
            return proc, int(m.group(1))
    sys.exit(f"annotate-ui ended (exit {proc.wait()}) without serving")


def call(port: int, method: str, path: str, body: dict | None = None, token: str = "") -> tuple[int, bytes]:
    c = http.client.HTTPConnection("127.0.0.1", port, timeout=60)
    data = json.dumps(body).encode() if body is not None else None
    headers = {"Content-Type": "application/json", "X-Eegexp-Token": token} if method == "POST" else {}
    c.request(method, path, body=data, headers=headers)
    r = c.getresponse()
    out = r.status, r.read()
    c.close()
    return out


def plan(clients: int, requests: int, frames: list[int], width: int, height: int, seed: int) -> list[list[tuple]]:
    """Each client's requests, in its order: reads of any frame, marks and skips of its own pairs."""
    rng = random.Random(seed)
    pairs = [(f, e) for f in frames for e in NAMES]
    owned = [pairs[c::clients] for c in range(clients)]
    out: list[list[tuple]] = [[] for _ in range(clients)]
    for i in range(requests):
        c = i % clients
        if rng.random() < 0.6 or not owned[c]:
            out[c].append(("GET", rng.choice(READS).format(f=rng.choice(frames)), None))
        else:
            f, e = rng.choice(owned[c])
            if rng.random() < 0.8:
                body = {"frame": f, "electrode": e, "u": round(rng.uniform(0, width - 1), 2),
                        "v": round(rng.uniform(0, height - 1), 2)}
                out[c].append(("POST", "/api/mark", body))
            else:
                out[c].append(("POST", "/api/skip", {"frame": f, "electrode": e}))
    return out


def threads_of(pid: int) -> int:
    try:
        return int(re.search(r"^Threads:\s+(\d+)", Path(f"/proc/{pid}/status").read_text(), re.M).group(1))
    except (OSError, AttributeError):
        return 0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--capture", type=Path, help="a capture session folder (default: capture one on the simulator)")
    ap.add_argument("--frames", type=int, default=40, help="frames of the session captured without --capture")
    ap.add_argument("--clients", type=int, default=50)
    ap.add_argument("--requests", type=int, default=5000)
    ap.add_argument("--max-threads", type=int, default=8,
                    help="requests the server handles at once (eegexp.annotation.server.MAX_THREADS, 8)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=RESULTS / "annotate_load.json")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        cap = a.capture.resolve() if a.capture else capture(tmp / "test", a.frames)
        frames = pd.read_csv(cap / "frames.csv")["frame"].astype(int).tolist()
        cam = json.loads((cap / "camera.json").read_text())
        width, height = int(cam["depth"]["width"]), int(cam["depth"]["height"])
        proc, port = start_server(cap, tmp / "annotations", a.max_threads)
        try:
            status, page = call(port, "GET", "/")
            token = re.search(rb'name="eegexp-token" content="([^"]+)"', page).group(1).decode()
            todo = plan(a.clients, a.requests, frames, width, height, a.seed)
            lat: list[float] = []
            failed: list[str] = []
            last: dict[tuple, dict] = {}  # (frame, electrode) -> the last action its owner had accepted
            lock = threading.Lock()
            idle = threads_of(proc.pid)  # before the load: the main thread and the libraries' own
            peak = [idle]
            running = threading.Event()
            running.set()

            def sample():
                while running.is_set():
                    peak[0] = max(peak[0], threads_of(proc.pid))
                    time.sleep(0.01)

            def client(reqs):
                for method, path, body in reqs:
                    t0 = time.perf_counter()
                    try:
                        code, _ = call(port, method, path, body, token)
                    except OSError as e:
                        code, why = 0, f"{type(e).__name__}: {e}"
                    dt = time.perf_counter() - t0
                    with lock:
                        lat.append(dt)
                        if code != 200:
                            failed.append(f"{method} {path}: {code or why}")
                        elif body is not None:
                            last[(body["frame"], body["electrode"])] = body
            sampler = threading.Thread(target=sample, daemon=True)
            sampler.start()
            workers = [threading.Thread(target=client, args=(r,)) for r in todo]
            t0 = time.perf_counter()
            for w in workers:
                w.start()
            for w in workers:
                w.join()
            wall = time.perf_counter() - t0
            running.clear()
            sampler.join()
            after_page = call(port, "GET", "/")[0]
            after_session = call(port, "GET", "/api/session")[0]
        finally:
            proc.terminate()
            proc.wait(30)
        got = pd.read_csv(tmp / "annotations" / "manual.csv")
        want = {k: v for k, v in last.items() if "u" in v}  # a skip leaves the pair out of manual.csv
        have = {(int(r.frame), r.electrode): (float(r.u), float(r.v)) for r in got.itertuples()}
        doubled = int(got.duplicated(["frame", "electrode"]).sum())
        lost = sum(k not in have for k in want)
        stale = sum(k in have and not np.allclose(have[k], (v["u"], v["v"])) for k, v in want.items())
        extra = sum(k not in want for k in have)
    lat_ms = np.array(lat) * 1e3
    n_post = sum(m == "POST" for reqs in todo for m, _, _ in reqs)
    if failed:
        print("failed requests (first 5):", *failed[:5], sep="\n  ")
    report({"clients": a.clients, "requests": len(lat), "marks_and_skips": n_post, "frames": len(frames),
            "max_threads": a.max_threads, "seconds": round(wall, 2), "requests_per_s": round(len(lat) / wall, 1),
            "median_ms": round(float(np.median(lat_ms)), 1), "p99_ms": round(float(np.percentile(lat_ms, 99)), 1),
            "failed": len(failed), "server_threads_idle": idle, "server_threads_peak": peak[0], "marks_in_csv": len(have),
            "lost": lost, "doubled": doubled, "stale": stale, "extra": extra,
            "page_after": after_page, "session_after": after_session}, a.out)
    if failed or lost or doubled or stale or extra or after_page != 200 or after_session != 200:
        sys.exit("the annotation server lost requests or marks under load (above)")


if __name__ == "__main__":
    main()
