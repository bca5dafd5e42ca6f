"""The artifact readers under random input (hypothesis): random valid artifacts round-trip through
their writer and reader; one random corruption of one field is refused with a message that names the
file (and the key or column)."""

import json
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from eegexp.artifacts import annotations, calibration, capture
from eegexp.core import geometry as geo
from eegexp.core.camera import PinholeCamera, RGBDCamera
from eegexp.core.errors import ArtifactError
from tests.helpers import NAMES

SETTINGS = settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
finite = st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False)


def rigid(rng_seed: int, distance: float) -> np.ndarray:
    rng = np.random.default_rng(rng_seed)
    t = rng.standard_normal(3)
    return geo.make_T(Rotation.random(random_state=rng_seed).as_matrix(), distance * t / np.linalg.norm(t))


@st.composite
def frames_tables(draw):
    n = draw(st.integers(1, 12))
    ids = sorted(draw(st.sets(st.integers(0, 10_000), min_size=n, max_size=n)))
    cols = {c: draw(st.lists(finite, min_size=n, max_size=n)) for c in capture.FRAME_COLUMNS[1:]}
    return pd.DataFrame({"frame": ids, **cols})


BAD_VALUES = [np.nan, np.inf, "abc", ""]


@SETTINGS
@given(frames_tables(), st.data())
def test_frames_csv_round_trips_and_one_bad_value_is_named(df, data):
    with tempfile.TemporaryDirectory() as tmp:
        capture.write_frames(tmp, df)
        back = capture.read_frames(tmp, images=False)
        pd.testing.assert_frame_equal(back, df, check_dtype=False, rtol=1e-12)
        row = data.draw(st.integers(0, len(df) - 1))
        col = data.draw(st.sampled_from(capture.FRAME_COLUMNS))
        bad = df.astype(object)
        bad.loc[row, col] = data.draw(st.sampled_from(BAD_VALUES + ([0.5] if col == "frame" else [])))
        bad.to_csv(Path(tmp) / "frames.csv", index=False)
        with pytest.raises(ArtifactError) as e:
            capture.read_frames(tmp, images=False)
        assert str(e.value).startswith(f"{Path(tmp) / 'frames.csv'}: line ")
        assert f"column '{col}'" in str(e.value) or (col == "frame" and "frame" in str(e.value))


@SETTINGS
@given(frames_tables())
def test_frames_csv_with_a_repeated_or_decreasing_frame_is_refused(df):
    if len(df) < 2:
        df = pd.concat([df, df.assign(frame=df["frame"] + 1)], ignore_index=True)
    bad = df.copy()
    bad.loc[1, "frame"] = bad.loc[0, "frame"] - 1 if bad.loc[0, "frame"] > 0 else bad.loc[0, "frame"]
    with tempfile.TemporaryDirectory() as tmp:
        bad.to_csv(Path(tmp) / "frames.csv", index=False)
        with pytest.raises(ArtifactError, match=r"frames.csv: line \d+ \(frame \d+\): (frame \d+ appears more than once|"
                                                r"the frame numbers increasing down the table)"):
            capture.read_frames(tmp, images=False)


@st.composite
def cameras(draw):
    def pinhole():
        w, h = draw(st.integers(16, 4096)), draw(st.integers(16, 4096))
        f = draw(st.floats(50, 5000))
        dist = tuple(draw(st.lists(st.floats(-0.5, 0.5), min_size=5, max_size=5)))
        # the principal point near the centre, inside the image (camera.json refuses one outside)
        return PinholeCamera(w, h, f, f * draw(st.floats(0.9, 1.1)), w / 2 + draw(st.floats(-min(20, w / 2), min(20, w / 2))),
                             h / 2 + draw(st.floats(-min(20, h / 2), min(20, h / 2))), dist)

    return RGBDCamera(pinhole(), pinhole(), rigid(draw(st.integers(0, 2**31)), draw(st.floats(0, 100))),
                      name=draw(st.text("abcdefgh_:0123", min_size=1, max_size=12)))


def leaves(d, prefix=""):
    """(path, keys) of every number in a JSON mapping: ``depth.fx``, ``T_K_C[0][3]``."""
    if isinstance(d, dict):
        for k, v in d.items():
            yield from leaves(v, f"{prefix}.{k}" if prefix else k)
    elif isinstance(d, list):
        for i, v in enumerate(d):
            yield from leaves(v, f"{prefix}[{i}]")
    elif isinstance(d, (int, float)) and not isinstance(d, bool):
        yield prefix


def set_leaf(d, path, value):
    import re

    parts = re.findall(r"\w+|\[\d+\]", path)
    node = d
    for p in parts[:-1]:
        node = node[int(p[1:-1])] if p.startswith("[") else node[p]
    last = parts[-1]
    if last.startswith("["):
        node[int(last[1:-1])] = value
    else:
        node[last] = value


@SETTINGS
@given(cameras(), st.data())
def test_camera_json_round_trips_and_one_bad_value_is_named(cam, data):
    with tempfile.TemporaryDirectory() as tmp:
        path = capture.write_camera(tmp, cam)
        back = capture.read_camera(tmp)
        assert back.depth.to_dict() == cam.depth.to_dict() and back.color.to_dict() == cam.color.to_dict()
        np.testing.assert_allclose(back.T_K_C, cam.T_K_C)
        d = json.loads(path.read_text())
        leaf = data.draw(st.sampled_from(sorted(leaves(d))))
        kind = data.draw(st.sampled_from(["string", "null", "drop"]))
        if kind == "drop" and "[" not in leaf:
            key = leaf
            head, _, last = leaf.rpartition(".")
            (d[head] if head else d).pop(last)
        else:
            key = leaf
            set_leaf(d, leaf, "12.5 mm" if kind == "string" else None)
        path.write_text(json.dumps(d))
        with pytest.raises(ArtifactError) as e:
            capture.read_camera(tmp)
        msg = str(e.value)
        assert msg.startswith(f"{path}: ")
        # the key named, or for a broken transform row or matrix its name
        assert key in msg or key.split("[")[0] in msg


@SETTINGS
@given(st.integers(0, 2**31), st.floats(200, 5000), st.floats(0, 1000), st.data())
def test_handeye_round_trips_and_is_refused_in_another_unit(seed, d_cam, d_board, data):
    T_R_K, T_EF_CB = rigid(seed, d_cam), rigid(seed + 1, d_board)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "handeye.json"
        path.write_text(json.dumps({"T_R_K": T_R_K.tolist(), "T_EF_CB": T_EF_CB.tolist()}))
        a, b = calibration.read_handeye(path)
        np.testing.assert_allclose(a, T_R_K)
        np.testing.assert_allclose(b, T_EF_CB)
        factor = data.draw(st.sampled_from([1e-3, 1e3]))
        T = T_R_K.copy()
        T[:3, 3] *= factor
        path.write_text(json.dumps({"T_R_K": T.tolist(), "T_EF_CB": T_EF_CB.tolist()}))
        with pytest.raises(ArtifactError, match=rf"^{path}: T_R_K puts the camera .* it must lie within 100-10000 mm"):
            calibration.read_handeye(path)


@st.composite
def references(draw):
    def click(name):
        return {"name": name, "u": draw(st.floats(0, 511)), "v": draw(st.floats(0, 423)), "x": draw(finite),
                "y": draw(finite), "z": draw(st.floats(300, 3000)), "normal": [0.0, 0.0, -1.0]}

    order = draw(st.permutations(NAMES))
    return {"session": "train", "frame": draw(st.integers(0, 100)), "annotator": "test", "units": "px; mm",
            "orientation": "identity", "electrodes": [click(n) for n in order]}


@SETTINGS
@given(references(), st.data())
def test_reference_json_round_trips_and_a_missing_or_bad_electrode_is_named(ref, data):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "reference.json"
        annotations.write_reference(path, ref)
        back = annotations.read_reference(path, NAMES)
        assert back["names"] == NAMES and back["frame"] == ref["frame"]
        by_name = {e["name"]: e for e in ref["electrodes"]}
        np.testing.assert_allclose(back["points_K"], [[by_name[n][k] for k in "xyz"] for n in NAMES])
        i = data.draw(st.integers(0, len(NAMES) - 1))
        broken = json.loads(path.read_text())
        if data.draw(st.booleans()):
            gone = broken["electrodes"].pop(i)["name"]
            path.write_text(json.dumps(broken))
            with pytest.raises(ArtifactError, match=rf"^{path}: electrode\(s\) \['{gone}'\] of eeg_cap.electrodes are not"):
                annotations.read_reference(path, NAMES)
        else:
            key = data.draw(st.sampled_from("uvxyz"))
            broken["electrodes"][i][key] = data.draw(st.sampled_from([None, "n/a", float("nan")]))
            path.write_text(json.dumps(broken))
            with pytest.raises(ArtifactError, match=rf"^{path}: key electrodes\[{i}\]\.{key} = "):
                annotations.read_reference(path, NAMES)


def test_fiducial_marks_read_each_fiducial_with_its_frame_and_name_what_is_missing(tmp_path):
    """fiducials.json (the annotation tool's fiducials mode) and a reference annotation's fiducials read alike:
    name -> its marks (each's frame, else the file's; its point); a missing or foreign fiducial, or one marked
    twice in a frame, is one error naming the file."""
    def click(name, frame=None):
        return {"name": name, "u": 1.0, "v": 2.0, "x": 3.0, "y": 4.0, "z": 5.0, **({} if frame is None else {"frame": frame})}

    path = tmp_path / "fiducials.json"
    annotations.write_fiducials(path, {"session": "s", "frame": 3, "annotator": "a", "units": "mm",
                                       "fiducials": [click("NAS"), click("LPA", 7), click("RPA", 9)]})
    marks = annotations.read_fiducial_marks(path)
    assert {n: [f for f, _ in m] for n, m in marks.items()} == {"NAS": [3], "LPA": [7], "RPA": [9]}
    assert np.array_equal(marks["LPA"][0][1], [3.0, 4.0, 5.0])
    for fids, want in (([click("NAS"), click("LPA")], r"\['RPA'\] not marked"),
                       ([click("NAS"), click("LPA"), click("LPA"), click("RPA")], r"fiducial\(s\) \['LPA'\] marked more than once"),
                       ([click("NAS"), click("LPA"), click("RPA"), click("Cz")], r"fiducials \[.*Cz.\]: only NAS, LPA, RPA")):
        path.write_text(json.dumps({"session": "s", "frame": 3, "fiducials": fids}))
        with pytest.raises(ArtifactError, match=f"{path}: {want}"):
            annotations.read_fiducial_marks(path)
    path.write_text(json.dumps({"session": "s", "frame": 3, "fiducials": [{**click("NAS"), "x": None}]}))
    with pytest.raises(ArtifactError, match=str(path)):
        annotations.read_fiducial_marks(path)


def test_a_references_fiducial_views_are_read_after_its_fiducials_and_a_bad_view_is_named(tmp_path):
    """reference.json's fiducial_views (the fiducials marked again in other frames) read with its fiducials:
    each fiducial's marks (frame, point), the reference frame's first; a view of no fiducial, or a second
    mark in a frame (a view without its frame is in the file's), is one error naming the file."""
    def click(name, frame=None, x=3.0):
        return {"name": name, "u": 1.0, "v": 2.0, "x": x, "y": 4.0, "z": 5.0, **({} if frame is None else {"frame": frame})}

    path = tmp_path / "reference.json"
    ref = {"session": "s", "frame": 3, "electrodes": [], "fiducials": [click(n) for n in ("NAS", "LPA", "RPA")],
           "fiducial_views": [click("NAS", 5, 7.0), click("LPA", 5), click("NAS", 8)]}
    path.write_text(json.dumps(ref))
    marks = annotations.read_fiducial_marks(path)
    assert {n: [f for f, _ in m] for n, m in marks.items()} == {"NAS": [3, 5, 8], "LPA": [3, 5], "RPA": [3]}
    assert np.array_equal(marks["NAS"][1][1], [7.0, 4.0, 5.0])
    for views, want in (([click("NAS")], r"fiducial\(s\) \['NAS'\] marked more than once in frame\(s\) \[3\]"),
                        ([click("Cz", 5)], r"fiducials \[.*'Cz'\]: only NAS, LPA, RPA"),
                        ([click("LPA", 5), click("LPA", 5)], r"fiducial\(s\) \['LPA'\] marked more than once in frame\(s\) \[5\]"),
                        ([{**click("NAS", 5), "z": float("nan")}], r"key fiducial_views\[0\]\.z = ")):
        path.write_text(json.dumps({**ref, "fiducial_views": views}))
        with pytest.raises(ArtifactError, match=f"^{path}: {want}"):
            annotations.read_fiducial_marks(path)
