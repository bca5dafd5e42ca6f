"""The annotation tool: a local web page for the paper's two human steps (2.2).

``eegexp annotate-ui results/tiny/capture/test``            manual labels of the test frames
``eegexp annotate-ui results/tiny/capture/train``           the reference annotation (one frame)
``python -m eegexp annotate-ui annotate_ui.mode=reference``  the same as a Hydra app
``eegexp annotate-ui path/to/session annotate_ui.mode=fiducials``  a session's NAS, LPA, RPA, for its head frame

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
  marked (clicks without depth nearby are refused: the reference needs 3D points);
- ``mode=fiducials``: ``annotations/{session}/fiducials.json`` (the train session's:
  ``annotations/fiducials.json``) once the nasion and both preauricular points are marked, each in a
  frame where it is seen (with ``annotate_ui.fiducial_views=n``, asked for in n frames each; the file
  is written again with every further mark); ``eegexp localize ... localize.fiducials_file=`` that file gives a montage
  its head frame where the network or labels have no fiducials.

Closing the browser or killing the server loses nothing; reopening continues. Only the files
of the given session are served, through fixed routes with validated frame numbers, and a
request with a bad value gets a 400 and a one-line message.
"""

from __future__ import annotations

import webbrowser
from pathlib import Path

import hydra
from omegaconf import DictConfig

from ..annotation.server import serve
from ..annotation.session import AnnotationSession
from ..artifacts.layout import AnnotationsDir, Layout
from ..core.errors import ConfigError
from . import CONF_PATH, run_app, run_stage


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
        if mode in ("auto", "fiducials"):
            raise ConfigError("annotate_ui.capture_dir: give the session folder (eegexp annotate-ui results/E/capture/test)"
                              + (" or annotate_ui.mode=manual|reference" if mode == "auto" else ""))
        capture_dir = Path(cfg.labels.manual_capture_dir if mode == "manual" else cfg.labels.reference_capture_dir)
    if not capture_dir.is_dir():
        raise ConfigError(f"annotate_ui.capture_dir: {capture_dir} is not a folder")
    mode = resolve_mode(cfg, capture_dir)
    folder = AnnotationsDir(cfg.out_dir)
    out = {"manual": folder.manual, "fiducials": folder.fiducials}.get(mode, folder.reference)
    hints = Path(ac.hints) if ac.hints else Layout(capture_dir.parent.parent).labels(capture_dir.name)
    return AnnotationSession(capture_dir, out, mode, list(cfg.eeg_cap.electrodes), int(cfg.labels.depth_search_px),
                             hints, spans_frames=cfg.labels.reference_mode == "per_electrode",
                             views=int(ac.fiducial_views))


def annotate_ui(cfg: DictConfig, progress: bool = True) -> Path:
    session = make_session(cfg)
    server = serve(session, int(cfg.annotate_ui.port), float(cfg.annotate_ui.request_timeout_s))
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
def app(cfg: DictConfig) -> None:
    run_stage("annotate-ui", annotate_ui, cfg)


def main() -> None:
    run_app("annotate-ui", app)


if __name__ == "__main__":
    main()
