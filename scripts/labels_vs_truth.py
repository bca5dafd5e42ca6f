"""The generated labels of every head session of a simulated study against the simulator's truth
(how good each phantom's labels are, its own reference annotation included).

    .venv/bin/python scripts/labels_vs_truth.py results/heads

Prints a Markdown table: per session, its phantom, its frames, and the labels' MAE per coordinate
(2D px, 3D mm) and mean Euclidean 3D distance against the truth, all electrodes (hidden ones too, as
the paper labels them); then, where the labels carry the fiducials, each fiducial's 3D label against
the truth: the median distance over the frames, and the length of the median error vector (the part
common to every frame, which a fusion of the frames keeps).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from eegexp.artifacts import capture as cap
from eegexp.artifacts.labels import read_labels
from eegexp.artifacts.layout import Layout
from eegexp.core import geometry as geo
from eegexp.core.data import FIDUCIALS
from eegexp.labels.quality import quality_table


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("root", type=Path, help="the study's folder, results/E")
    args = ap.parse_args()
    L = Layout(args.root)
    rows = ["| session | phantom | frames | 2D MAE (px) | 3D MAE (mm) | 3D mean distance (mm) |", "|---|---|---|---|---|---|"]
    fid_rows = ["| session | " + " | ".join(f"{n}: median / common (mm)" for n in FIDUCIALS) + " |",
                "|---|" + "---|" * len(FIDUCIALS)]
    for labels in sorted(L.label_dir.path.glob("*.parquet")):
        session = labels.stem
        c = L.capture(session)
        if not c.has_truth:
            continue
        static = json.loads(c.truth_static.read_text())
        names = list(static["electrode_names"])
        truth = cap.read_truth_electrodes(c, ["frame", "electrode", "x", "y", "z", "u", "v"])
        gen = read_labels(labels)
        if "fiducials_H" in static and set(FIDUCIALS) <= set(gen["electrode"]):
            fid_rows.append(f"| {session} | {fiducial_errors(c, static, gen)} |")
        gen = gen[gen["electrode"].isin(names)]  # the fiducials have no rows in the truth's table
        q = quality_table(gen, {"truth": truth}, names).set_index("target")
        rows.append(f"| {session} | {static.get('phantom') or '-'} | {gen['frame'].nunique()} | {q.loc['2d', 'mae']:.2f} | "
                    f"{q.loc['3d', 'mae']:.2f} | {q.loc['3d', 'dist_mean']:.2f} |")
    print("\n".join(rows))
    if len(fid_rows) > 2:
        print("\n" + "\n".join(fid_rows))


def fiducial_errors(c, static: dict, gen) -> str:
    """Each fiducial's labels against the truth in K of every frame: 'median distance / common error'."""
    f_H = dict(zip(static["fiducial_names"], np.asarray(static["fiducials_H"], dtype=float)))
    poses = cap.read_truth_poses(c).set_index("frame")
    out = []
    for n in FIDUCIALS:
        g = gen[gen["electrode"] == n].sort_values("frame")
        T_K_H = cap.poses(poses.loc[g["frame"].to_numpy()].reset_index(), "K_")
        true_K = geo.transform_points(T_K_H, np.broadcast_to(f_H[n], (len(g), 1, 3)))[:, 0]
        err = g[["x", "y", "z"]].to_numpy(float) - true_K
        out.append(f"{np.median(np.linalg.norm(err, axis=1)):.2f} / {np.linalg.norm(np.median(err, axis=0)):.2f}")
    return " | ".join(out)


if __name__ == "__main__":
    main()
