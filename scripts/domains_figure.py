"""The figure of docs/workflow.md's appearance shifts: one frame of the test session as the Kinect films
the phantom, then under each of domains=subject's shifts alone, each cropped around the head.

    python scripts/domains_figure.py docs/img/domains.png
"""

import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from eegexp.capture.sim.render import PART_WALL  # noqa: E402
from eegexp.capture.sim.rig import make_sim_rig  # noqa: E402
from eegexp.config.composition import compose  # noqa: E402
from eegexp.core import geometry as geo  # noqa: E402
from eegexp.stages.capture import planned_poses  # noqa: E402

SHIFTS = [None, "colors", "light", "wall", "camera"]
FRAME = 1


def frame(shift):
    cfg = compose(["domains=subject", *([f"capture.sessions.test.domains=[{shift}]"] if shift else [])])
    rig = make_sim_rig(cfg, "test")
    rig.prepare(FRAME)
    rig.robot.move_to(planned_poses(cfg, "test")[FRAME])
    f = rig.camera.grab()
    w, true = rig.world, rig.world.true_camera
    head = w.caster.cast(true.color, geo.inv(w.T_K_O()) @ true.T_K_C, true.T_K_C).part != PART_WALL
    rows, cols = np.flatnonzero(head.any(1)), np.flatnonzero(head.any(0))
    cy, cx, half = (rows[0] + rows[-1]) // 2, (cols[0] + cols[-1]) // 2, int(1.6 * max(np.ptp(rows), np.ptp(cols)))
    crop = f.color[max(cy - half, 0): cy + half, max(cx - int(1.5 * half), 0): cx + int(1.5 * half)]
    return crop, f"{shift or 'the phantom'}: {true.name}, {f.depth.shape[1]}x{f.depth.shape[0]} depth"


def main(out: str) -> None:
    fig, axes = plt.subplots(1, len(SHIFTS), figsize=(3.2 * len(SHIFTS), 2.6))
    for ax, shift in zip(axes, SHIFTS):
        img, title = frame(shift)
        ax.imshow(img)
        ax.set_title(title, fontsize=8)
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    print(f"wrote {out}")


if __name__ == "__main__":
    main(sys.argv[1])
