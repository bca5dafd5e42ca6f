"""A montage's error against the simulator's truth split along the scalp's normal and across it: whether its
electrodes stand outside (+) or inside (-) the truth's, apart from where on the scalp they are.

    .venv/bin/python scripts/montage_radial.py results/heads_floor small

after the session's montage (``localize/{session}/montage.csv``, in the head frame). The normals are radial
from a sphere fitted to the true electrodes, in the true head frame (from the truth's fiducials). Prints
the mean error, the mean of its part along the normal (and of that part's size) and of the part across it.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from eegexp.artifacts import capture as cap
from eegexp.artifacts.layout import Layout
from eegexp.core import geometry as geo


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("root", type=Path, help="the study's folder, results/E")
    ap.add_argument("session", help="a head session with a montage in the head frame")
    args = ap.parse_args()
    L = Layout(args.root)
    static = cap.read_truth_static(L.capture(args.session))
    fid = dict(zip(static["fiducial_names"], np.asarray(static["fiducials_H"], dtype=float)))
    T = geo.head_transform(fid["NAS"], fid["LPA"], fid["RPA"])
    truth = dict(zip(static["electrode_names"], geo.transform_points(T, np.asarray(static["electrodes_H"], dtype=float))))
    P = np.array(list(truth.values()))
    centre = np.linalg.lstsq(np.c_[2 * P, np.ones(len(P))], (P**2).sum(1), rcond=None)[0][:3]
    m = pd.read_csv(L.localize(args.session).path / "montage.csv")
    m = m[m["kind"] == "electrode"]
    true = np.array([truth[n] for n in m["name"]])
    normal = (true - centre) / np.linalg.norm(true - centre, axis=1, keepdims=True)
    d = m[["x", "y", "z"]].to_numpy(float) - true
    along = np.sum(d * normal, axis=1)
    across = np.linalg.norm(d - along[:, None] * normal, axis=1)
    print(f"{args.session}: mean error {np.linalg.norm(d, axis=1).mean():.2f} mm; along the normal {along.mean():+.2f} "
          f"(its size {np.abs(along).mean():.2f}); across it {across.mean():.2f}")


if __name__ == "__main__":
    main()
