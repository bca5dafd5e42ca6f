"""A fiducials.json for a simulated session, as a digitizer would give it: NAS, LPA and RPA in K of the
session's first frame and of ``--frames - 1`` more spread over the session (the simulator's truth, plus
``--noise-mm`` per axis), for `localize.fiducials=marked localize.fiducials_file=OUT`.

    .venv/bin/python scripts/digitized_fiducials.py results/heads/capture/small /tmp/small.json --frames 5

The montage carries each reading into its model frame by the registration of the frame it was taken
in and takes each fiducial's median (docs/workflow.md, the head frame).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from eegexp.artifacts import capture as cap
from eegexp.artifacts.annotations import write_fiducials
from eegexp.capture.sim.annotator import fiducial_view_marks, reference_fiducials


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("session", type=Path, help="a simulated capture session, results/E/capture/S")
    ap.add_argument("out", type=Path, help="the fiducials.json to write")
    ap.add_argument("--frames", type=int, default=1, help="frames the fiducials are taken in (default 1)")
    ap.add_argument("--noise-mm", type=float, default=None, help="the digitizer's error per axis (default none)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    first = int(cap.frame_ids(cap.session(args.session))[0])
    marks = [{**f, "frame": first} for f in reference_fiducials(args.session, first, args.noise_mm, args.seed)]
    if not marks:
        raise SystemExit(f"{args.session}: no fiducials in the truth (not a simulated head session)")
    marks += fiducial_view_marks(args.session, first, args.frames, args.noise_mm, args.seed)
    write_fiducials(args.out, {"session": args.session.name, "frame": first, "annotator": "simulated digitizer",
                               "units": "px (u, v), mm (x, y, z in K of the frame)", "fiducials": marks})
    print(f"{args.out}: NAS, LPA, RPA in frames {sorted({m['frame'] for m in marks})}")


if __name__ == "__main__":
    main()
