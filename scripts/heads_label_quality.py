"""Label quality of the 8- and 32-electrode caps on heads of each adult size, against the truth.

    .venv/bin/python scripts/heads_label_quality.py [--results results/heads_labels] [--train 300] [--test 100]

For each head (small: 165 x 135 mm, the 5th percentile of women; medium: 187 x 150 mm; large:
205 x 165 mm, the 95th percentile of men; each with its own 3 mm smooth deformation) and each
cap (``sim_8ch`` with the paper's one-frame reference; ``biosemi32`` with a reference that spans
frames, ``labels.reference_mode=per_electrode``; and ``sim_8ch`` with one as well), Snakemake runs
the DAG of ``experiment=paper`` up to ``labels/quality.csv`` with smaller train and test sessions
(the 50-frame calibration session as in the paper); then, on the same captures, the 32-electrode
cap's labels by ``experiment=refined``'s methods (registered frames, electrodes from many
views, projected pixels). The labels against the simulator's truth are collected into
``{results}/label_quality.csv`` and a Markdown table, ``{results}/label_quality.md``.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
HEADS = {"small": (165, 135, 1), "medium": (187, 150, 2), "large": (205, 165, 3)}  # length, breadth, seed
CAPS = {"8 (one frame)": ("sim_8ch", "one"), "8 (per electrode)": ("sim_8ch", "per_electrode"),
        "32 (per electrode)": ("biosemi32", "per_electrode")}
REFINED = "labels={reference_mode: per_electrode, refine: {method: colored, model: fused}, electrodes: views, pixel: project}"


def run(results: Path, head: str, cap: str, n_train: int, n_test: int, refined: bool = False) -> Path:
    length, breadth, seed = HEADS[head]
    cap_name, mode = CAPS[cap]
    name = f"{head}-{cap_name}-{mode}"
    config = [
        "experiment=paper", f"experiment_name={name}", f"paths={{results: {results}}}", f"eeg_cap={cap_name}",
        REFINED if refined else f"labels={{reference_mode: {mode}}}",
        f"capture={{sessions: {{train: {{n_frames: {n_train}}}, test: {{n_frames: {n_test}}}}}}}",
        f"rig={{sim: {{scene: {{head: {{length_mm: {length}, breadth_mm: {breadth}, deformation_mm: 3.0, "
        f"deformation_seed: {seed}}}}}}}}}",
    ]
    quality = results / name / "labels" / "quality.csv"
    t = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "snakemake", "--cores", "2", "-q", "--config", *config, "--", str(quality)],
                       cwd=ROOT, capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"{name}: snakemake failed\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}")
    print(f"{name}{' (refined)' if refined else ''}: {time.perf_counter() - t:.0f} s", flush=True)
    return quality


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", type=Path, default=ROOT / "results" / "heads_labels")
    ap.add_argument("--train", type=int, default=300)
    ap.add_argument("--test", type=int, default=100)
    args = ap.parse_args()
    results = args.results.resolve()
    rows = []

    def row(quality: Path, head: str, cap: str, method: str):
        q = pd.read_csv(quality)
        q = q[(q["method"] == method) & (q["reference"] == "truth")].set_index("target")
        rows.append({"head": head, "length x breadth (mm)": "{} x {}".format(*HEADS[head][:2]), "electrodes": cap,
                     "labels": method, "2D MAE (px)": q.loc["2d", "mae"], "3D MAE (mm)": q.loc["3d", "mae"],
                     "3D mean (mm)": q.loc["3d", "dist_mean"], "3D p95 (mm)": q.loc["3d", "dist_p95"]})

    for head in HEADS:
        for cap in CAPS:
            row(run(results, head, cap, args.train, args.test), head, cap, "paper")
    for head in HEADS:  # the same captures, the best labels (experiment=refined's methods)
        row(run(results, head, "32 (per electrode)", args.train, args.test, refined=True), head, "32 (per electrode)",
            "refined+views+projected")
    df = pd.DataFrame(rows)
    df.to_csv(results / "label_quality.csv", index=False)
    md = df.to_markdown(index=False, floatfmt=".2f")
    (results / "label_quality.md").write_text(md + "\n")
    print(md)


if __name__ == "__main__":
    main()
