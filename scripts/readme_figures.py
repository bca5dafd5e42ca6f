"""Pictures of one captured frame for the README: color as the camera gives it, the color
registered into the depth frame, and the depth.

    python scripts/readme_figures.py results/tiny/capture/train 0 docs/img
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from eegexp.artifacts import capture as cap
from eegexp.core.camera import register_color_to_depth
from eegexp.core.io import read_png


def main(session: str, frame: int, out: str) -> None:
    session_dir, out_dir = Path(session), Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    cam = cap.read_camera(session_dir)
    cpath, dpath = cap.session(session_dir).frame_pngs(frame)
    color, depth = read_png(cpath, True), read_png(dpath, False)
    reg = register_color_to_depth(color, depth, cam)
    name = session_dir.name
    cv2.imwrite(str(out_dir / f"{name}_color.jpg"), cv2.cvtColor(cv2.resize(color, (960, 540)), cv2.COLOR_RGB2BGR),
                [cv2.IMWRITE_JPEG_QUALITY, 88])
    # a full-resolution crop of the color image around whatever is not the wall
    diff = np.abs(color.astype(int) - np.median(color.reshape(-1, 3), axis=0)).sum(-1) > 60
    vv, uu = np.nonzero(cv2.erode(diff.astype(np.uint8), np.ones((5, 5), np.uint8)))
    if len(vv):
        cu, cv_ = int(np.median(uu)), int(np.median(vv))
        u0, v0 = np.clip(cu - 240, 0, 1920 - 480), np.clip(cv_ - 180, 0, 1080 - 360)
        crop = color[v0 : v0 + 360, u0 : u0 + 480]
        cv2.imwrite(str(out_dir / f"{name}_color_crop.jpg"), cv2.cvtColor(crop, cv2.COLOR_RGB2BGR),
                    [cv2.IMWRITE_JPEG_QUALITY, 90])
    big = reg.copy()
    truth = session_dir / "truth" / "electrodes.csv"
    if truth.exists():  # mark the simulator's true electrode pixels
        el = pd.read_csv(truth)
        for r in el[el.frame == frame].itertuples():
            c = (0, 255, 0) if r.visible else (255, 0, 0)
            cv2.drawMarker(big, (int(round(r.u)), int(round(r.v))), c, cv2.MARKER_CROSS, 7, 1)
    cv2.imwrite(str(out_dir / f"{name}_registered.png"), cv2.cvtColor(big, cv2.COLOR_RGB2BGR))
    valid = depth > 0
    lo = np.percentile(depth[valid], 1)
    hi = lo + 350.0  # a window over the head; the wall behind saturates
    d8 = np.clip((depth.astype(float) - lo) / (hi - lo) * 255, 0, 255).astype(np.uint8)
    vis = cv2.applyColorMap(255 - d8, cv2.COLORMAP_TURBO)
    vis[~valid] = 0
    cv2.imwrite(str(out_dir / f"{name}_depth.png"), vis)
    print(f"wrote {name}_color.jpg, {name}_registered.png, {name}_depth.png to {out_dir}")


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]), sys.argv[3])
