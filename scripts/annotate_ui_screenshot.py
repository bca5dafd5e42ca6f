"""The annotation tool's page for the README, mid-way through a frame of a simulated session:
a person's clicks are played from the simulator's truth, in headless Chromium.

    python scripts/annotate_ui_screenshot.py results/tiny/capture/test docs/img/annotate_ui.png
"""

from __future__ import annotations

import sys
import tempfile
import threading
from pathlib import Path

import pandas as pd
from playwright.sync_api import sync_playwright

from eegexp.annotation.server import serve
from eegexp.annotation.session import AnnotationSession
from eegexp.config.composition import compose

ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
        "--disable-component-update", "--disable-sync"]


def main(session_dir: str, out: str, frame: int = 0, n_marked: int = 5) -> None:
    cap = Path(session_dir)
    names = list(compose([]).eeg_cap.electrodes)
    truth = pd.read_csv(cap / "truth" / "electrodes.csv")
    t = truth[truth.frame == frame].set_index("electrode")
    with tempfile.TemporaryDirectory() as tmp:
        s = AnnotationSession(cap, Path(tmp) / "manual.csv", "manual", names, 3,
                              cap.parent.parent / "labels" / f"{cap.name}.parquet")
        srv = serve(s, 0)
        threading.Thread(target=srv.serve_forever, daemon=True).start()
        with sync_playwright() as p:
            b = p.chromium.launch(executable_path="/usr/bin/chromium", headless=True, args=ARGS)
            page = b.new_page(viewport={"width": 1280, "height": 760})
            page.goto(f"http://127.0.0.1:{srv.server_address[1]}/")
            page.wait_for_selector(f"canvas[data-frame='{frame}']")
            c = page.locator("canvas")
            box = c.bounding_box()

            def screen(u, v):
                d = c.evaluate("c => ({...c.dataset})")
                k, ox, oy = float(d["scale"]), float(d["ox"]), float(d["oy"])
                return box["x"] + ox + (u + 0.5) * k, box["y"] + oy + (v + 0.5) * k

            cu, cv = t["u"].mean(), t["v"].mean()
            page.mouse.move(*screen(cu, cv))
            for _ in range(5):  # zoom in on the head with the wheel
                page.mouse.wheel(0, -100)
                page.wait_for_timeout(100)
            for name in names[:n_marked]:
                page.mouse.click(*screen(float(t.loc[name, "u"]), float(t.loc[name, "v"])))
                page.wait_for_timeout(200)
            page.mouse.move(*screen(float(t.loc[names[n_marked], "u"]) + 1, float(t.loc[names[n_marked], "v"])))
            page.wait_for_timeout(200)
            page.screenshot(path=out)
            b.close()
        srv.shutdown()


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
