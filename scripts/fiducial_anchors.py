"""Where the labels' fiducials could come from, on a simulated head session: each way of putting NAS,
LPA and RPA into the phantom model's frame M, and the fused fiducials it would give, against the truth.

    .venv/bin/python scripts/fiducial_anchors.py results/heads small

after the session's refined labels (docs/results.md, the labels' floor on the unseen phantoms). Each
frame's labels carry M's fiducials into its K by the frame's registration; fused under the simulator's
true head pose of every frame (the montage's own registration set apart), their median lands off the
true fiducials by what the table prints. The anchors: the reference frame's eq. (1) pose (today's: the
model is built from that frame), its registration, a consensus of every frame's registration and the
robot's motion since the reference frame (with the calibration's hand-eye, or the one the phantom stage
solved again from the registrations), and the fiducials digitized in n frames (the truth in each one's
K, a perfect digitizer), each carried by its own frame's registration, their median (200 random draws
of n frames: the median and the 90th percentile of the draws' errors).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from eegexp.artifacts import capture as cap
from eegexp.artifacts.annotations import fiducials_of, read_reference_json
from eegexp.artifacts.calibration import read_handeye
from eegexp.artifacts.jsonfiles import read_json
from eegexp.artifacts.layout import Layout
from eegexp.artifacts.phantom import read_registration
from eegexp.core import geometry as geo
from eegexp.core.data import FIDUCIALS


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("root", type=Path, help="the study's folder, results/E")
    ap.add_argument("session", help="a head session with refined labels and a phantom of its own")
    ap.add_argument("--draws", type=int, default=200)
    args = ap.parse_args()
    L, s = Layout(args.root), args.session
    reg = read_registration(L.label_dir.registration(s))
    reg = reg[reg["accepted"]]
    frames = reg["frame"].to_numpy()
    c = L.capture(s)
    static = cap.read_truth_static(c)
    f_H = np.array([dict(zip(static["fiducial_names"], static["fiducials_H"]))[n] for n in FIDUCIALS], float)
    T_K_H = cap.poses(cap.read_truth_poses(c).set_index("frame").loc[frames].reset_index(), "K_")
    T_M_K = cap.poses(reg)
    T_R_EF = cap.poses(cap.read_frames(c, images=False).set_index("frame").loc[frames].reset_index())
    ref = read_reference_json(L.reference_of(s))
    r = int(ref["frame"])
    f_Kref = np.array([fiducials_of(ref)[n] for n in FIDUCIALS])
    T_R_EF_ref = cap.pose_of(cap.read_frames(c, images=False), r, str(c.frames_csv))
    X, _ = read_handeye(L.handeye)
    solved = read_json(L.phantom_dir_of(s).electrodes).get("calibration_check", {}).get("T_R_K")
    T_H_M = geo.inv(T_K_H) @ geo.inv(T_M_K)  # M to H through each frame's registration and the truth

    def fused_error(F_M: np.ndarray) -> np.ndarray:
        H = np.einsum("fij,nj->fni", T_H_M[:, :3, :3], F_M) + T_H_M[:, None, :3, 3]
        return np.linalg.norm(np.median(H, 0) - f_H, axis=1)

    def consensus(T_R_K: np.ndarray) -> np.ndarray:
        """The reference frame's pose in M as each frame sees it: its registration after the robot's motion
        back to the reference frame (eq. (2) at both poses); the median of the fiducials so placed."""
        seen = T_M_K @ geo.inv(geo.inv(T_R_EF) @ T_R_K) @ (geo.inv(T_R_EF_ref) @ T_R_K)
        return np.median(geo.transform_points(seen, np.broadcast_to(f_Kref, (len(seen), 3, 3))), 0)

    rows = [("the reference frame's eq. (1) pose (the model's anchor)", fused_error(geo.transform_points(
        geo.inv(T_R_EF_ref) @ X, f_Kref)))]
    if r in frames:
        rows.append(("the reference frame's registration", fused_error(geo.transform_points(
            T_M_K[list(frames).index(r)], f_Kref))))
    rows.append(("a consensus of the registrations, motions by the calibration", fused_error(consensus(X))))
    if solved is not None:
        rows.append(("the same, motions by the hand-eye solved again", fused_error(consensus(np.array(solved)))))
    print(f"{s}: {len(frames)} registered frames, reference frame {r}\n")
    print("| anchor | " + " / ".join(FIDUCIALS) + " (mm) |\n|---|---|")
    for name, e in rows:
        print(f"| {name} | {' / '.join(f'{x:.2f}' for x in e)} |")
    per_frame = geo.transform_points(T_M_K @ T_K_H, np.broadcast_to(f_H, (len(frames), 3, 3)))
    rng = np.random.default_rng(0)
    print("\n| digitized in n frames | median of the draws | 90th percentile |\n|---|---|---|")
    for n in (1, 3, 5, 10, 20):
        if n > len(frames):
            break
        e = np.array([fused_error(np.median(per_frame[rng.choice(len(frames), n, replace=False)], 0))
                      for _ in range(args.draws)])
        print(f"| {n} | {' / '.join(f'{x:.2f}' for x in np.median(e, 0))} | "
              f"{' / '.join(f'{x:.2f}' for x in np.percentile(e, 90, 0))} |")


if __name__ == "__main__":
    main()
