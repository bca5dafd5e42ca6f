"""The generated labels of every head session of a simulated study against the simulator's truth
(how good each phantom's labels are, its own reference annotation included).

    .venv/bin/python scripts/labels_vs_truth.py results/heads

Prints a Markdown table: per session, its phantom, its frames, and the labels' MAE per coordinate
(2D px, 3D mm) and mean Euclidean 3D distance against the truth, all electrodes (hidden ones too, as
the paper labels them).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from eegexp.artifacts import capture as cap
from eegexp.artifacts.labels import read_labels
from eegexp.artifacts.layout import Layout
from eegexp.labels.quality import quality_table


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("root", type=Path, help="the study's folder, results/E")
    args = ap.parse_args()
    L = Layout(args.root)
    rows = ["| session | phantom | frames | 2D MAE (px) | 3D MAE (mm) | 3D mean distance (mm) |", "|---|---|---|---|---|---|"]
    for labels in sorted(L.label_dir.path.glob("*.parquet")):
        session = labels.stem
        c = L.capture(session)
        if not c.has_truth:
            continue
        static = json.loads(c.truth_static.read_text())
        names = list(static["electrode_names"])
        truth = cap.read_truth_electrodes(c, ["frame", "electrode", "x", "y", "z", "u", "v"])
        gen = read_labels(labels)
        gen = gen[gen["electrode"].isin(names)]  # the fiducials the labels may carry have no true labels here
        q = quality_table(gen, {"truth": truth}, names).set_index("target")
        rows.append(f"| {session} | {static.get('phantom') or '-'} | {gen['frame'].nunique()} | {q.loc['2d', 'mae']:.2f} | "
                    f"{q.loc['3d', 'mae']:.2f} | {q.loc['3d', 'dist_mean']:.2f} |")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
