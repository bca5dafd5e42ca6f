"""The annotation tool: a local web page for the paper's two human steps (2.2).

``eegexp annotate-ui results/tiny/capture/test``            manual labels of the test frames
``eegexp annotate-ui results/tiny/capture/train``           the reference annotation (one frame)
``python -m eegexp.annotate_ui annotate_ui.mode=reference``  the same as a Hydra app

A small HTTP server bound to 127.0.0.1 (a free port unless ``annotate_ui.port`` is set)
serves one page: the registered color frame (zoom with the wheel, pan by dragging with the
right button or with the space bar held), the cap's electrodes in order, the depth under the
cursor. A click marks the current electrode's centre; keys skip an electrode that is not
visible, undo, and go to the next or previous frame. The generated label (from
``labels/{session}.parquet``, where it exists) can be shown as a hint and is off by default,
so the manual labels stay independent.

Every click is saved at once (atomic writes): a progress file ``{output}.progress.json``
beside the output, and the output itself, exactly as the simulated annotators write it:

- ``mode=manual``: ``annotations/manual.csv`` (frame, electrode, u, v, x, y, z), 3D through
  the depth with the label stage's lookup (NaN where there is no depth near the click);
- ``mode=reference``: ``annotations/reference.json`` once every electrode of one frame is
  marked (clicks without depth nearby are refused: the reference needs 3D points).

Closing the browser or killing the server loses nothing; reopening continues. Only the files
of the given session are served, through fixed routes with validated frame numbers, and a
request with a bad value gets a 400 and a one-line message.
"""

from __future__ import annotations

import json
import logging
import math
import re
import threading
import webbrowser
from functools import lru_cache
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from pathlib import Path
from urllib.parse import unquote, urlsplit

import cv2
import hydra
import numpy as np
import pandas as pd
from omegaconf import DictConfig

from .annotate import clicks_to_reference
from .app import CONF_PATH, run_stage
from .camera import RGBDCamera, register_color_to_depth
from .capture import frame_paths
from .errors import ArtifactError, ConfigError
from .export import FIDUCIALS
from .io import read_csv, read_json, read_png, write_csv, write_json
from .labels import depth_at_click
from .manual import MANUAL_COLUMNS

log = logging.getLogger("eegexp.annotate_ui")

MODES = ("auto", "manual", "reference")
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
                 hints: Path | None = None):
        self.capture_dir = Path(capture_dir)
        self.out = Path(out)
        self.mode = mode
        self.electrodes = list(electrodes)
        # the reference frame may also carry the fiducials (optional: they define the head frame for export)
        self.optional = list(FIDUCIALS) if mode == "reference" else []
        self.names = self.electrodes + self.optional
        self.search_px = int(search_px)
        self.progress_path = self.out.with_name(self.out.name + ".progress.json")
        self.lock = threading.Lock()
        if not (self.capture_dir / "frames.csv").exists():
            raise ArtifactError(f"{self.capture_dir}: no frames.csv (is this a capture session folder?)")
        self.frames = [int(f) for f in read_csv(self.capture_dir / "frames.csv", ["frame"])["frame"]]
        self.camera = RGBDCamera.load(self.capture_dir / "camera.json")
        self.height, self.width = self.camera.depth.shape
        self.hints = self._load_hints(hints)
        self.marks: dict[int, list[dict]] = {f: [] for f in self.frames}
        self._load()

    # --- persistence ----------------------------------------------------------------------

    def _load_hints(self, path: Path | None) -> dict[int, list[dict]]:
        if path is None or not Path(path).exists():
            return {}
        df = pd.read_parquet(path)
        return {int(f): g[["electrode", "u", "v", "visible"]].to_dict("records") for f, g in df.groupby("frame")}

    def _load(self) -> None:
        if self.progress_path.exists():
            state = read_json(self.progress_path)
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
            df = read_csv(self.out, MANUAL_COLUMNS)
            for r in df.itertuples():
                if int(r.frame) in self.marks and r.electrode in self.electrodes:
                    self.marks[int(r.frame)].append({"electrode": r.electrode, "u": float(r.u), "v": float(r.v),
                                                     **_xyz((r.x, r.y, r.z))})
        else:
            ref = read_json(self.out)
            f = int(ref.get("frame", -1))
            if f in self.marks:
                self.marks[f] = [{"electrode": e["name"], "u": float(e["u"]), "v": float(e["v"]),
                                  **_xyz((e["x"], e["y"], e["z"]))}
                                 for e in ref.get("electrodes", []) + ref.get("fiducials", [])
                                 if e.get("name") in self.names and "u" in e]

    def _save(self, frame: int) -> None:
        write_json(self.progress_path, {"mode": self.mode, "session": self.capture_dir.name,
                                        "electrodes": self.names,
                                        "marks": {str(f): a for f, a in self.marks.items() if a}})
        if self.mode == "manual":
            rows = [{"frame": f, "electrode": a["electrode"], "u": a["u"], "v": a["v"],
                     "x": _nan(a["x"]), "y": _nan(a["y"]), "z": _nan(a["z"])}
                    for f in self.frames for a in self.marks[f] if not a.get("skipped")]
            write_csv(self.out, pd.DataFrame(rows, columns=MANUAL_COLUMNS))
        elif self._complete(frame):
            clicks = np.array([[self._mark(frame, n)["u"], self._mark(frame, n)["v"]] for n in self.electrodes])
            ref = clicks_to_reference(self.capture_dir, frame, self.electrodes, clicks, self.search_px,
                                      "annotation tool (eegexp annotate-ui)")
            fid = [{"name": n, "u": m["u"], "v": m["v"], "x": m["x"], "y": m["y"], "z": m["z"],
                    "source": "annotation tool (eegexp annotate-ui)"}
                   for n in self.optional if (m := self._mark(frame, n)) is not None and not m.get("skipped")]
            if fid:
                ref["fiducials"] = fid
            write_json(self.out, ref)
            log.info("reference annotation of frame %d complete -> %s", frame, self.out)

    # --- queries ----------------------------------------------------------------------------

    def _mark(self, frame: int, name: str) -> dict | None:
        return next((a for a in self.marks[frame] if a["electrode"] == name), None)

    def _complete(self, frame: int) -> bool:
        return all(self._mark(frame, n) is not None for n in self.electrodes)

    def _handled(self, frame: int) -> bool:
        """Every name of the frame marked or skipped (the fiducials too, in the reference mode)."""
        return all(self._mark(frame, n) is not None for n in self.names)

    def n_done(self) -> int:
        return sum(self._handled(f) for f in self.frames)

    def frame_state(self, frame: int) -> dict:
        frame = self.check_frame(frame)
        nxt = next((n for n in self.names if self._mark(frame, n) is None), None)
        return {"frame": frame, "marks": self.marks[frame], "current": nxt, "done": nxt is None}

    def summary(self) -> dict:
        first_open = next((f for f in self.frames if not self._handled(f)), self.frames[0])
        if self.mode == "reference":  # continue on the frame being annotated
            first_open = next((f for f in self.frames if self.marks[f]), first_open)
        return {"mode": self.mode, "session": self.capture_dir.name, "capture_dir": str(self.capture_dir),
                "output": str(self.out), "electrodes": self.names, "optional": self.optional, "width": self.width, "height": self.height,
                "frames": [{"frame": f, "done": self._handled(f), "n": sum(not a.get("skipped") for a in self.marks[f])}
                           for f in self.frames],
                "start": first_open, "has_hints": bool(self.hints), "search_px": self.search_px}

    def check_frame(self, frame) -> int:
        try:
            f = int(frame)
        except (TypeError, ValueError):
            raise BadRequest(f"frame {frame!r} is not a frame number") from None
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
        return read_png(frame_paths(self.capture_dir, self.check_frame(frame))[1], color=False)

    @lru_cache(maxsize=16)  # noqa: B019
    def color_png(self, frame: int) -> bytes:
        """The color frame registered into the depth frame K, where the labels' pixels live."""
        color_path = frame_paths(self.capture_dir, self.check_frame(frame))[0]
        reg = register_color_to_depth(read_png(color_path, color=True), self.depth(frame), self.camera)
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
            if self.mode == "reference":
                raise BadRequest(f"{e}: the reference needs the depth under each electrode") from None
            p = np.full(3, np.nan)
        with self.lock:
            self.marks[frame] = [a for a in self.marks[frame] if a["electrode"] != electrode]
            self.marks[frame].append({"electrode": electrode, "u": round(u, 2), "v": round(v, 2), **_xyz(p)})
            self._save(frame)
        return self.frame_state(frame)

    def skip(self, frame, electrode) -> dict:
        frame, electrode = self.check_frame(frame), self.check_electrode(electrode)
        if self.mode == "reference" and electrode not in self.optional:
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


# --- HTTP ---------------------------------------------------------------------------------

ROUTES_GET = {
    re.compile(r"/"): "page",
    re.compile(r"/favicon\.ico"): "favicon",
    re.compile(r"/api/session"): "session",
    re.compile(r"/api/frame/(?P<frame>[^/]+)"): "frame",
    re.compile(r"/api/hints/(?P<frame>[^/]+)"): "hints",
    re.compile(r"/frame/(?P<frame>[^/]+)/color\.png"): "color",
    re.compile(r"/frame/(?P<frame>[^/]+)/depth\.u16"): "depth",
}
ROUTES_POST = {"/api/mark": "mark", "/api/skip": "skip", "/api/undo": "undo"}


def page_html() -> bytes:
    return resources.files("eegexp").joinpath("data/annotate_ui.html").read_bytes()


def make_handler(session: AnnotationSession):
    class Handler(BaseHTTPRequestHandler):
        server_version = "eegexp-annotate"

        def log_message(self, fmt, *args):  # requests to the debug log, not the terminal
            log.debug("%s %s", self.address_string(), fmt % args)

        def _send(self, status: int, body: bytes, ctype: str) -> None:
            self.send_response(status)
            self.send_header("Content-Type", ctype)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            self.send_header("X-Content-Type-Options", "nosniff")
            self.end_headers()
            if self.command != "HEAD":
                self.wfile.write(body)

        def _json(self, obj, status: int = 200) -> None:
            self._send(status, json.dumps(obj).encode(), "application/json")

        def _error(self, status: int, message: str) -> None:
            self._json({"error": message}, status)

        def _dispatch(self, fn) -> None:
            try:
                fn()
            except BadRequest as e:
                self._error(HTTPStatus.BAD_REQUEST, str(e))
            except Exception as e:  # the page shows it; the server keeps running
                log.exception("request %s failed", self.path)
                self._error(HTTPStatus.INTERNAL_SERVER_ERROR, f"{type(e).__name__}: {e}")

        def do_GET(self):
            self._dispatch(self._get)

        def do_HEAD(self):
            self._dispatch(self._get)

        def do_POST(self):
            self._dispatch(self._post)

        def _get(self):
            # fixed routes only: no path of the request ever reaches the file system
            path = urlsplit(self.path).path
            for rx, name in ROUTES_GET.items():
                m = rx.fullmatch(path)
                if m:
                    break
            else:
                return self._error(HTTPStatus.NOT_FOUND, f"not found: {path}")
            if name == "favicon":
                return self._send(HTTPStatus.NO_CONTENT, b"", "image/x-icon")
            if name == "page":
                return self._send(200, page_html(), "text/html; charset=utf-8")
            if name == "session":
                return self._json(session.summary())
            frame = session.check_frame(unquote(m["frame"]))
            if name == "frame":
                return self._json(session.frame_state(frame))
            if name == "hints":
                return self._json(session.hints.get(frame, []))
            if name == "color":
                return self._send(200, session.color_png(frame), "image/png")
            return self._send(200, session.depth_bytes(frame), "application/octet-stream")

        def _post(self):
            path = urlsplit(self.path).path
            if path not in ROUTES_POST:
                return self._error(HTTPStatus.NOT_FOUND, f"not found: {path}")
            try:
                n = int(self.headers.get("Content-Length", "0"))
            except ValueError:
                raise BadRequest("bad Content-Length") from None
            if not 0 < n <= MAX_BODY:
                raise BadRequest(f"a request body of 1 to {MAX_BODY} bytes is expected")
            try:
                body = json.loads(self.rfile.read(n))
            except (json.JSONDecodeError, UnicodeDecodeError):
                raise BadRequest("the body is not JSON") from None
            if not isinstance(body, dict):
                raise BadRequest("the body must be a JSON object")
            action = ROUTES_POST[path]
            if action == "mark":
                return self._json(session.mark(body.get("frame"), body.get("electrode"), body.get("u"), body.get("v")))
            if action == "skip":
                return self._json(session.skip(body.get("frame"), body.get("electrode")))
            return self._json(session.undo(body.get("frame")))

    return Handler


def serve(session: AnnotationSession, port: int = 0) -> ThreadingHTTPServer:
    """A server on 127.0.0.1 (``port`` 0: a free one); call ``serve_forever`` on it."""
    try:
        server = ThreadingHTTPServer(("127.0.0.1", int(port)), make_handler(session))
    except OSError as e:
        raise ConfigError(f"annotate_ui.port: cannot listen on 127.0.0.1:{port}: {e.strerror}") from None
    server.daemon_threads = True
    return server


# --- the app --------------------------------------------------------------------------------

def resolve_mode(cfg: DictConfig, capture_dir: Path) -> str:
    mode = cfg.annotate_ui.mode
    if mode == "auto":
        mode = "manual" if capture_dir.resolve() == Path(cfg.labels.manual_capture_dir).resolve() \
            or capture_dir.name == "test" else "reference"
    return mode


def make_session(cfg: DictConfig) -> AnnotationSession:
    ac = cfg.annotate_ui
    capture_dir = Path(ac.capture_dir) if ac.capture_dir else None
    mode = ac.mode
    if capture_dir is None:
        if mode == "auto":
            raise ConfigError("annotate_ui.capture_dir: give the session folder (eegexp annotate-ui results/E/capture/test) "
                              "or annotate_ui.mode=manual|reference")
        capture_dir = Path(cfg.labels.manual_capture_dir if mode == "manual" else cfg.labels.reference_capture_dir)
    if not capture_dir.is_dir():
        raise ConfigError(f"annotate_ui.capture_dir: {capture_dir} is not a folder")
    mode = resolve_mode(cfg, capture_dir)
    out = Path(cfg.out_dir) / ("manual.csv" if mode == "manual" else "reference.json")
    hints = Path(ac.hints) if ac.hints else capture_dir.parent.parent / "labels" / f"{capture_dir.name}.parquet"
    return AnnotationSession(capture_dir, out, mode, list(cfg.cap.electrodes), int(cfg.labels.depth_search_px), hints)


def annotate_ui(cfg: DictConfig, progress: bool = True) -> Path:
    session = make_session(cfg)
    server = serve(session, int(cfg.annotate_ui.port))
    url = f"http://127.0.0.1:{server.server_address[1]}/"
    print(f"eegexp annotate-ui: {session.mode} annotation of {session.capture_dir} "
          f"({session.n_done()}/{len(session.frames)} frames done)\n  open {url}\n"
          f"  every click is saved to {session.out}; Ctrl-C stops the server", flush=True)
    if cfg.annotate_ui.open_browser:
        webbrowser.open(url)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        print(f"eegexp annotate-ui: stopped; {session.n_done()}/{len(session.frames)} frames done, saved in "
              f"{session.out}", flush=True)
    finally:
        server.server_close()
    return session.out


@hydra.main(version_base="1.3", config_path=CONF_PATH, config_name="config")
def main(cfg: DictConfig) -> None:
    run_stage("annotate-ui", annotate_ui, cfg)


if __name__ == "__main__":
    main()
