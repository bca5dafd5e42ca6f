"""The calibrate stage on a simulated checkerboard session."""

import json

import numpy as np
import pandas as pd
import pytest
from scipy.spatial.transform import Rotation

from eegexp.core import geometry as geo
from eegexp.core.camera import PinholeCamera

T_R_K_TRUE = geo.make_T(Rotation.from_rotvec([-1.8, 1.8, -0.66]).as_matrix(), [-392.8, 0.0, 1086.0])
T_EF_CB_TRUE = geo.make_T(Rotation.from_rotvec([-1.8, 1.8, -0.66]).as_matrix(), [61.3, 140.0, 201.4])


PINHOLE = PinholeCamera(512, 424, 365.5, 365.5, 254.9, 205.4)  # no distortion: rays are linear in (u, v)


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    """The tiny calib session captured and calibrated on the simulator."""
    from eegexp.config.composition import compose
    from eegexp.stages.calibrate import calibrate
    from eegexp.stages.capture import capture

    root = tmp_path_factory.mktemp("cal")
    cap = root / "capture" / "calib"
    capture(compose(["session=calib", f"out_dir={cap}"]), progress=False)
    cfg = compose([f"calibration.capture_dir={cap}", f"out_dir={root / 'calibration'}"])
    return root, calibrate(cfg, progress=False)


def test_calibrate_stage_artifacts(calibrated, tmp_path):
    from eegexp.artifacts.calibration import read_handeye as load_handeye

    root, handeye = calibrated
    out = root / "calibration"
    rep = pd.read_csv(out / "report.csv")
    assert rep["method"].tolist() == ["qr24", "qr24_refine", "shah", "li"]
    assert rep["selected"].sum() == 1
    assert rep.loc[rep.selected, "method"].item() == handeye["method"]
    # best = the lowest held-out position error
    assert rep.loc[rep.selected, "position_mm_mean"].item() == rep["position_mm_mean"].min()
    det = pd.read_csv(out / "detections.csv")
    assert len(det) == 14 and det["found"].all()
    assert set(handeye["pairs"]["eval"]).isdisjoint(handeye["pairs"]["solve"])
    assert len(handeye["pairs"]["eval"]) == 4 and len(handeye["pairs"]["solve"]) == 10
    T_R_K, T_EF_CB = load_handeye(out / "handeye.json")
    truth = json.loads((root / "capture" / "calib" / "truth" / "static.json").read_text())
    # the simulator hides mm-level robot and camera errors: the calibration lands within a few mm
    dt, dr = geo.pose_distance(T_R_K, np.array(truth["T_R_K"]))
    assert dt < 15.0 and dr < 1.0
    assert (rep["position_mm_mean"] < 10).all() and (rep["rotation_deg_mean"] < 2).all()
    # the depth's offset over the boards: each frame's median from thousands of pixels, their mean near the
    # simulated camera's 1 mm bias within what PnP's distance error (about a millimetre a frame) leaves
    from eegexp.artifacts.calibration import read_depth_offset, read_detections

    assert (det["depth_pixels"] > 1000).all() and det["depth_offset_mm"].notna().all()
    depth = handeye["depth"]
    assert depth["frames"] == 14 and 0.1 < depth["stderr_mm"] < 0.8
    assert abs(depth["offset_mm"] - 1.0) < 3 * depth["stderr_mm"]
    assert read_depth_offset(out / "handeye.json") == depth["offset_mm"]
    np.testing.assert_allclose(depth["offset_mm"], det["depth_offset_mm"].mean())
    # read back through its spec: a frame whose board was not found has empty cells, and passes
    det.loc[0, ["found", "reprojection_px", "depth_offset_mm", "K_x", "K_rz"]] = [False, np.nan, np.nan, np.nan, np.nan]
    det["reason"] = det["reason"].astype(object)
    det.loc[0, ["reason", "use", "depth_pixels"]] = ["board not found", "dropped", 0]
    det.to_csv(tmp_path / "detections.csv", index=False)
    back = read_detections(tmp_path / "detections.csv")
    assert (back["reason"] == "").sum() == 13 and not back.loc[0, "found"] and back["found"].sum() == 13


def test_calibrate_select_a_method(calibrated):
    from eegexp.config.composition import compose
    from eegexp.stages.calibrate import calibrate

    root, _ = calibrated
    cfg = compose([f"calibration.capture_dir={root / 'capture' / 'calib'}", f"out_dir={root / 'cal_qr24'}",
                   "calibration.select=qr24", "calibration.methods=[qr24,shah]"])
    handeye = calibrate(cfg, progress=False)
    assert handeye["method"] == "qr24" and set(handeye["errors"]) == {"qr24", "shah"}


def test_calibrate_fails_cleanly_on_a_missing_frame(calibrated, tmp_path):
    import shutil

    from eegexp.config.composition import compose
    from eegexp.core.errors import ArtifactError
    from eegexp.stages.calibrate import calibrate

    root, _ = calibrated
    cap = tmp_path / "calib"
    shutil.copytree(root / "capture" / "calib", cap)
    (cap / "frames" / "000003_color.png").unlink()
    cfg = compose([f"calibration.capture_dir={cap}", f"out_dir={tmp_path / 'out'}"])
    with pytest.raises(ArtifactError, match="000003_color.png"):
        calibrate(cfg, progress=False)
    assert not (tmp_path / "out" / "handeye.json").exists()


def test_the_label_stages_take_the_measured_depth_offset_out_and_name_a_calibration_without_one(calibrated, tmp_path):
    from types import SimpleNamespace

    from eegexp.artifacts.capture import session_frames
    from eegexp.core.errors import ArtifactError
    from eegexp.stages.inputs import label_depth_offset

    root, handeye = calibrated
    path = root / "calibration" / "handeye.json"
    assert label_depth_offset(SimpleNamespace(depth_offset=False, handeye=str(path))) is None
    off = label_depth_offset(SimpleNamespace(depth_offset=True, handeye=str(path)))
    assert off == handeye["depth"]["offset_mm"]
    from eegexp.calibration.depth import with_depth_offset

    session = session_frames(root / "capture" / "calib")
    raw, taken = session.load_depth(0), with_depth_offset(session, off).load_depth(0)
    seen = raw > off
    np.testing.assert_allclose(taken[seen], raw[seen] - off, rtol=0, atol=1e-3)
    assert (taken[~seen] == 0).all()
    old = tmp_path / "handeye.json"  # one written before the calibration measured the offset
    old.write_text(json.dumps({k: v for k, v in handeye.items() if k != "depth"}))
    with pytest.raises(ArtifactError, match=r"handeye.json: no measured depth offset .*labels.depth_offset=true"):
        label_depth_offset(SimpleNamespace(depth_offset=True, handeye=str(old)))
