"""The annotate, manual, labels and label-quality stages on the shared simulated study."""

import json
import shutil

import numpy as np
import pandas as pd
import pytest

from eegexp.core.errors import ArtifactError


def test_reference_annotation_file(study):
    r, _ = study
    ref = json.loads((r / "annotations" / "reference.json").read_text())
    assert ref["orientation"] == "identity"
    assert [e["name"] for e in ref["electrodes"]] == ["Fz", "FC1", "FC2", "C3", "Cz", "C4", "CPz", "Pz"]
    truth = pd.read_csv(r / "capture" / "train" / "truth" / "electrodes.csv")
    t0 = truth[truth.frame == ref["frame"]].set_index("electrode")
    assert t0["visible"].all()  # the annotator picked a frame with every electrode in view
    for e in ref["electrodes"]:
        # a 1 px click error and the depth noise move the 3D point by a few mm at most
        assert np.linalg.norm([e["x"] - t0.loc[e["name"], "x"], e["y"] - t0.loc[e["name"], "y"],
                               e["z"] - t0.loc[e["name"], "z"]]) < 10


def test_labels_parquet_and_quality(study):
    r, _ = study
    df = pd.read_parquet(r / "labels" / "train.parquet")
    assert list(df.columns) == ["frame", "electrode", "x", "y", "z", "u", "v", "visible", "distance_mm"]
    assert len(df) == 12 * (8 + 3) and df["visible"].dtype == bool  # the 8 electrodes and the 3 fiducials
    # occluded electrodes keep their labels (as in the paper); only the flag says so
    assert df[["x", "y", "z"]].notna().all().all()
    q = pd.read_csv(r / "labels" / "quality.csv").set_index(["target", "reference"])
    assert q.loc[("2d", "truth"), "mae"] < 3.0 and q.loc[("3d", "truth"), "mae"] < 8.0
    assert q.loc[("2d", "manual"), "mae"] < 3.0 and q.loc[("2d", "manual"), "acc"] > 0.99
    man = pd.read_csv(r / "annotations" / "manual.csv")
    assert list(man.columns) == ["frame", "electrode", "u", "v", "x", "y", "z"] and len(man) > 10


def test_labels_fail_on_a_corrupt_or_missing_depth_png(study, tmp_path):
    from eegexp.config.composition import compose
    from eegexp.stages.labels import labels

    r, base = study
    cap = tmp_path / "train"
    shutil.copytree(r / "capture" / "train", cap)
    bad = cap / "frames" / "000003_depth.png"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    cfg = compose(base + ["session=train", f"labels.capture_dir={cap}", f"out_dir={tmp_path / 'labels'}"])
    with pytest.raises(ArtifactError, match="000003_depth.png"):
        labels(cfg, progress=False)
    assert not (tmp_path / "labels" / "train.parquet").exists()
    bad.unlink()
    with pytest.raises(ArtifactError, match="000003_depth.png"):
        labels(cfg, progress=False)
    assert not (tmp_path / "labels" / "train.parquet").exists()


def test_annotation_on_a_depth_hole_names_the_electrode(study, tmp_path):
    import cv2

    from eegexp.config.composition import compose
    from eegexp.stages.annotate import annotate

    r, base = study
    cap = tmp_path / "train"
    shutil.copytree(r / "capture" / "train", cap)
    truth = pd.read_csv(cap / "truth" / "electrodes.csv")
    cz = truth[(truth.frame == 0) & (truth.electrode == "Cz")].iloc[0]
    path = cap / "frames" / "000000_depth.png"
    depth = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    u, v = int(round(cz.u)), int(round(cz.v))
    depth[v - 8 : v + 9, u - 8 : u + 9] = 0
    cv2.imwrite(str(path), depth)
    cfg = compose(base + [f"labels.reference_capture_dir={cap}", "labels.reference_frame=0",
                          f"out_dir={tmp_path / 'ann'}"])
    with pytest.raises(ArtifactError, match=r"000000_depth.png: electrode Cz: no depth within 3 px"):
        annotate(cfg, progress=False)
    assert not (tmp_path / "ann" / "reference.json").exists()


def test_a_click_that_slips_off_its_electrode_is_made_again(study, tmp_path):
    """The one-frame simulated annotator: a noisy click whose pixel reads the wall behind (as at a grazing
    view) is clicked again, until its depth is the electrode's; the other clicks are the draws of before."""
    import cv2

    from eegexp.capture.sim.annotator import reference_clicks

    r, _ = study
    cap = tmp_path / "train"
    shutil.copytree(r / "capture" / "train", cap)
    names = ["Fz", "FC1", "FC2", "C3", "Cz", "C4", "CPz", "Pz"]
    frame, before = reference_clicks(cap, names, 0, 2.0, seed=7, search_px=3)
    truth = pd.read_csv(cap / "truth" / "electrodes.csv")
    cz = truth[(truth.frame == frame) & (truth.electrode == "Cz")].iloc[0]
    i = names.index("Cz")
    u, v = (int(x) for x in np.rint(before[i]))
    assert (u, v) != (int(round(cz.u)), int(round(cz.v)))  # the noise moved the click off the true pixel
    path = cap / "frames" / f"{frame:06d}_depth.png"
    depth = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    depth[v, u] = int(cz.z + 300)  # the wall, 30 cm behind the electrode, under the click
    cv2.imwrite(str(path), depth)

    again, after = reference_clicks(cap, names, frame, 2.0, seed=7, search_px=3)
    assert again == frame
    others = [k for k in range(len(names)) if k != i]
    np.testing.assert_array_equal(after[others], before[others])
    assert not np.array_equal(after[i], before[i])
    got = depth[int(np.rint(after[i][1])), int(np.rint(after[i][0]))]
    assert abs(float(got) - cz.z) < 10.0  # the new click gets the electrode's depth
    assert np.linalg.norm(after[i] - [cz.u, cz.v]) < 4 * 2.0  # a click of the same noise, not a search
