"""The state of one annotation in the annotation tool: every click, skip and undo of every frame,
loaded from and saved to disk at once (atomic writes), and the annotation files it makes
exactly as the simulated annotators make them (:mod:`eegexp.artifacts.annotations`)."""

from __future__ import annotations

import logging
import math
import re
import threading
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from ..artifacts import annotations
from ..artifacts import capture as cap
from ..artifacts.annotations import FIDUCIALS, POINT_COLUMNS
from ..artifacts.labels import read_labels
from ..artifacts.layout import CaptureDir, progress_file
from ..core.camera import register_color_to_depth
from ..core.errors import ArtifactError
from ..labels.transfer import clicks_to_reference, depth_at_click

log = logging.getLogger("eegexp.annotate_ui")

MAX_BODY = 4096


class BadRequest(ValueError):
    """A request the server refuses with 400 and this message."""


class AnnotationSession:
    """The state of one annotation: the clicks of every frame, loaded from and saved to disk.

    ``marks[frame]`` is the ordered list of actions on that frame (``undo`` pops the last):
    ``{"electrode", "u", "v", "x", "y", "z"}`` for a click, ``{"electrode", "skipped": True}``
    for an electrode marked as not visible.
    """

    def __init__(self, capture_dir: Path, out: Path, mode: str, electrodes: list[str], search_px: int,
                 hints: Path | None = None, spans_frames: bool = False, views: int = 1):
        self.capture_dir = Path(capture_dir)
        self.out = Path(out)
        self.mode = mode
        # a reference that spans frames (labels.reference_mode=per_electrode), and the fiducials mode: each
        # name marked once, in any frame; marking it again elsewhere moves it there
        self.spans = (bool(spans_frames) and mode == "reference") or mode == "fiducials"
        # the fiducials mode asks for NAS, LPA and RPA alone, each where it is seen (the ears face away
        # from most frames)
        self.electrodes = list(FIDUCIALS) if mode == "fiducials" else list(electrodes)
        # the fiducials mode may ask for each in several frames (the montage takes the median of their marks);
        # a mark in another frame is then one more, not a move, and the file is written once each has one
        self.views = max(int(views), 1) if mode == "fiducials" else 1
        # the reference frame may also carry the fiducials (optional: they define the head frame for export)
        self.optional = list(FIDUCIALS) if mode == "reference" else []
        self.names = self.electrodes + self.optional
        self.search_px = int(search_px)
        self.progress_path = progress_file(self.out)
        self.lock = threading.RLock()  # the server's threads: every read and edit of the marks under it
        self.session = CaptureDir(self.capture_dir)
        if not self.session.frames_csv.exists():
            raise ArtifactError(f"{self.capture_dir}: no frames.csv (is this a capture session folder?)")
        self.frames = cap.frame_ids(self.session)
        self.camera = cap.read_camera(self.session)
        self.height, self.width = self.camera.depth.shape
        self.hints = self._load_hints(hints)
        self.marks: dict[int, list[dict]] = {f: [] for f in self.frames}
        self._where: dict[str, list[int]] | None = None  # spanning frames: where each name is marked (_marked_in)
        self._load()

    # --- persistence ----------------------------------------------------------------------

    def _load_hints(self, path: Path | None) -> dict[int, list[dict]]:
        if path is None or not Path(path).exists():
            return {}
        df = read_labels(path)
        return {int(f): g[["electrode", "u", "v", "visible"]].to_dict("records") for f, g in df.groupby("frame")}

    def _load(self) -> None:
        if self.progress_path.exists():
            state = annotations.read_progress(self.progress_path)
            if state.get("mode") != self.mode or state.get("session") != self.capture_dir.name:
                raise ArtifactError(f"{self.progress_path}: progress of a {state.get('mode')} annotation of session "
                                    f"{state.get('session')!r}, not {self.mode} of {self.capture_dir.name!r}")
            for f, acts in state.get("marks", {}).items():
                if int(f) in self.marks:
                    self.marks[int(f)] = [a for a in acts if a.get("electrode") in self.names]
            log.info("continuing %s: %d of %d frames done", self.progress_path, self.n_done(), len(self.frames))
        elif self.out.exists():  # an annotation made elsewhere (or earlier): edit it, never wipe it
            self._import_output()
            log.info("started from the existing %s", self.out)

    def _import_output(self) -> None:
        if self.mode == "manual":
            df = annotations.read_manual(self.out)
            for r in df.itertuples():
                if int(r.frame) in self.marks and r.electrode in self.electrodes:
                    self.marks[int(r.frame)].append({"electrode": r.electrode, "u": float(r.u), "v": float(r.v),
                                                     **_xyz((r.x, r.y, r.z))})
        else:
            ref = (annotations.read_fiducials_json if self.mode == "fiducials" else annotations.read_reference_json)(self.out)
            for e in ref.get("electrodes", []) + ref.get("fiducials", []):
                f = int(e.get("frame", ref.get("frame", -1)))
                if f in self.marks and e.get("name") in self.names and "u" in e:
                    self.marks[f].append({"electrode": e["name"], "u": float(e["u"]), "v": float(e["v"]),
                                          **_xyz((e["x"], e["y"], e["z"]))})

    def _save(self, frame: int) -> None:
        self._where = None  # the marks changed
        annotations.write_progress(self.progress_path, {"mode": self.mode, "session": self.capture_dir.name,
                                        "electrodes": self.names,
                                        "marks": {str(f): a for f, a in self.marks.items() if a}})
        if self.mode == "manual":
            rows = [{"frame": f, "electrode": a["electrode"], "u": a["u"], "v": a["v"],
                     "x": _nan(a["x"]), "y": _nan(a["y"]), "z": _nan(a["z"])}
                    for f in self.frames for a in self.marks[f] if not a.get("skipped")]
            annotations.write_points(self.out, pd.DataFrame(rows, columns=POINT_COLUMNS))
        elif self.mode == "fiducials":
            if self._complete(frame):
                self._write_fiducials()
        elif self._complete(frame):
            where = {n: self._marked_in(n) if self.spans else frame for n in self.names}
            if self.spans:  # the reference frame: the one with the most electrodes (the first of those)
                counts = {f: sum(where[n] == f for n in self.electrodes) for f in self.frames}
                frame = max(self.frames, key=lambda f: (counts[f], -f))
            clicks = np.array([[self._mark(where[n], n)["u"], self._mark(where[n], n)["v"]] for n in self.electrodes])
            ref = clicks_to_reference(cap.session_frames(self.capture_dir), frame, self.electrodes, clicks, self.search_px,
                                      "annotation tool (eegexp annotate-ui)",
                                      frames=[where[n] for n in self.electrodes] if self.spans else None)
            fid = [{"name": n, "u": m["u"], "v": m["v"], "x": m["x"], "y": m["y"], "z": m["z"],
                    "source": "annotation tool (eegexp annotate-ui)", **({} if where[n] == frame else {"frame": where[n]})}
                   for n in self.optional
                   if where[n] is not None and (m := self._mark(where[n], n)) is not None and not m.get("skipped")]
            if fid:
                ref["fiducials"] = fid
            annotations.write_reference(self.out, ref)
            log.info("reference annotation of frame %d complete (electrodes in %d frame(s)) -> %s", frame,
                     len({where[n] for n in self.electrodes}), self.out)

    def _write_fiducials(self) -> None:
        where = {n: self._marked_frames(n) for n in self.electrodes}
        source = "annotation tool (eegexp annotate-ui)"
        marks = {"session": self.capture_dir.name, "frame": where["NAS"][0], "annotator": source,
                 "units": "px (u, v), mm (x, y, z in K of the frame)",
                 "fiducials": [{"name": n, **{k: m[k] for k in ("u", "v", "x", "y", "z")}, "frame": f, "source": source}
                               for n in self.electrodes for f in where[n] for m in [self._mark(f, n)]]}
        annotations.write_fiducials(self.out, marks)
        log.info("fiducials marked in frame(s) %s -> %s", sorted({f for fs in where.values() for f in fs}), self.out)

    # --- queries ----------------------------------------------------------------------------

    def _mark(self, frame: int, name: str) -> dict | None:
        return next((a for a in self.marks[frame] if a["electrode"] == name), None)

    def _marked_frames(self, name: str) -> list[int]:
        """The frames where ``name`` is marked (a reference that spans frames: one; the fiducials mode: as many
        as it asks for, or more), in the session's order."""
        if self._where is None:  # one pass over the marks, kept until the next edit
            self._where = {}
            for f in self.frames:
                for a in self.marks[f]:
                    if not a.get("skipped"):
                        self._where.setdefault(a["electrode"], []).append(f)
        return self._where.get(name, [])

    def _marked_in(self, name: str) -> int | None:
        """The (first) frame where ``name`` is marked (a reference that spans frames), or None."""
        return next(iter(self._marked_frames(name)), None)

    def _complete(self, frame: int) -> bool:
        if self.spans:
            return all(self._marked_in(n) is not None for n in self.electrodes)
        return all(self._mark(frame, n) is not None for n in self.electrodes)

    def _open(self, frame: int, name: str) -> bool:
        """``name`` still to do on ``frame``: neither marked nor skipped there (spanning frames: nor
        marked in another frame)."""
        if self._mark(frame, name) is not None:
            return False
        return not (self.spans and len(self._marked_frames(name)) >= self.views)

    def _handled(self, frame: int) -> bool:
        """Every name of the frame marked or skipped (the fiducials too, in the reference mode)."""
        return not any(self._open(frame, n) for n in self.names)

    def n_done(self) -> int:
        with self.lock:
            return sum(self._handled(f) for f in self.frames)

    def frame_state(self, frame: int) -> dict:
        frame = self.check_frame(frame)
        with self.lock:  # a copy of the marks: the response is written after the lock is let go
            nxt = next((n for n in self.names if self._open(frame, n)), None)
            elsewhere = {n: f for n in self.names if (f := self._marked_in(n)) is not None and f != frame} if self.spans else {}
            return {"frame": frame, "marks": [dict(a) for a in self.marks[frame]], "current": nxt, "done": nxt is None,
                    "elsewhere": elsewhere}

    def summary(self) -> dict:
        with self.lock:
            return self._summary()

    def _summary(self) -> dict:
        first_open = next((f for f in self.frames if not self._handled(f)), self.frames[0])
        if self.mode == "reference" and not self.spans:  # continue on the frame being annotated
            first_open = next((f for f in self.frames if self.marks[f]), first_open)
        return {"mode": self.mode, "session": self.capture_dir.name, "capture_dir": str(self.capture_dir),
                "output": str(self.out), "electrodes": self.names, "optional": self.optional, "width": self.width, "height": self.height,
                "frames": [{"frame": f, "done": self._handled(f), "n": sum(not a.get("skipped") for a in self.marks[f])}
                           for f in self.frames],
                "start": first_open, "has_hints": bool(self.hints), "search_px": self.search_px,
                "spans_frames": self.spans, "views": self.views}

    def check_frame(self, frame) -> int:
        """A frame number of this session: an int (not a bool, not a float) or a string of digits (a URL's)."""
        if isinstance(frame, str) and re.fullmatch(r"-?[0-9]{1,9}", frame):
            f = int(frame)
        elif isinstance(frame, (int, np.integer)) and not isinstance(frame, (bool, np.bool_)):
            f = int(frame)
        else:
            raise BadRequest(f"frame {frame!r} is not a frame number")
        if f not in self.marks:
            raise BadRequest(f"frame {f} is not in session {self.capture_dir.name}")
        return f

    def check_electrode(self, name) -> str:
        if name not in self.names:
            raise BadRequest(f"electrode {name!r} is not on the cap ({', '.join(self.names)})")
        return name

    # --- images -----------------------------------------------------------------------------

    @lru_cache(maxsize=16)  # noqa: B019 (one session object per server)
    def depth(self, frame: int) -> np.ndarray:
        return cap.read_depth(self.session, self.check_frame(frame), self.camera)

    @lru_cache(maxsize=16)  # noqa: B019
    def color_png(self, frame: int) -> bytes:
        """The color frame registered into the depth frame K, where the labels' pixels live."""
        color_path = self.session.color_png(self.check_frame(frame))
        reg = register_color_to_depth(cap.read_color(self.session, frame, self.camera), self.depth(frame), self.camera)
        ok, buf = cv2.imencode(".png", cv2.cvtColor(reg, cv2.COLOR_RGB2BGR))
        if not ok:
            raise ArtifactError(f"{color_path}: could not encode the registered frame")
        return buf.tobytes()

    def depth_bytes(self, frame: int) -> bytes:
        return np.ascontiguousarray(self.depth(frame), dtype="<u2").tobytes()

    # --- edits --------------------------------------------------------------------------------

    def mark(self, frame, electrode, u, v) -> dict:
        frame, electrode = self.check_frame(frame), self.check_electrode(electrode)
        u, v = _number(u, "u"), _number(v, "v")
        if not (-0.5 <= u < self.width - 0.5 and -0.5 <= v < self.height - 0.5):
            raise BadRequest(f"pixel ({u:.1f}, {v:.1f}) is outside the {self.width}x{self.height} frame")
        try:
            p = depth_at_click(self.depth(frame), self.camera.depth, np.array([u, v]), self.search_px)[0]
        except ValueError as e:
            if self.mode != "manual":
                raise BadRequest(f"{e}: the {self.mode} annotation needs the depth under each point") from None
            p = np.full(3, np.nan)
        with self.lock:
            for f in self.frames if self.spans and self.views == 1 else [frame]:  # spanning: one mark in all
                self.marks[f] = [a for a in self.marks[f] if a["electrode"] != electrode or (f != frame and a.get("skipped"))]
            self.marks[frame].append({"electrode": electrode, "u": round(u, 2), "v": round(v, 2), **_xyz(p)})
            self._save(frame)
            return self.frame_state(frame)

    def skip(self, frame, electrode) -> dict:
        frame, electrode = self.check_frame(frame), self.check_electrode(electrode)
        if self.mode == "reference" and not self.spans and electrode not in self.optional:
            raise BadRequest("the reference frame needs every electrode: pick a frame where all are visible "
                             f"(only the fiducials {', '.join(self.optional)} may be skipped)")
        with self.lock:
            self.marks[frame] = [a for a in self.marks[frame] if a["electrode"] != electrode]
            self.marks[frame].append({"electrode": electrode, "skipped": True})
            self._save(frame)
            return self.frame_state(frame)

    def undo(self, frame) -> dict:
        frame = self.check_frame(frame)
        with self.lock:
            if self.marks[frame]:
                self.marks[frame].pop()
                self._save(frame)
            return self.frame_state(frame)


def _number(x, name: str) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
        raise BadRequest(f"{name}={x!r} is not a finite number")
    return float(x)


def _nan(x):
    return np.nan if x is None else x


def _xyz(p) -> dict:
    return {k: (None if not np.isfinite(c) else round(float(c), 3)) for k, c in zip("xyz", p)}
