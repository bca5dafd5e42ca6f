"""Export to EEG software (BIDS, ASA, FIF), read back with MNE."""

import json
import shutil

import mne
import numpy as np
import pandas as pd
import pytest

from eegexp.config.composition import compose
from eegexp.core import geometry as geo
from eegexp.core.errors import ArtifactError
from eegexp.core.geometry import head_transform
from eegexp.stages.export import export

NAMES = ["Fz", "FC1", "FC2", "C3", "Cz", "C4", "CPz", "Pz"]


def test_head_frame_matches_mne(rng):
    for _ in range(5):
        nas, lpa, rpa = rng.normal(0, 80, (3, 3))
        T = head_transform(nas, lpa, rpa)
        ref = mne.transforms.get_ras_to_neuromag_trans(nas, lpa, rpa)  # MNE's own construction
        np.testing.assert_allclose(T, ref, atol=1e-9)
        h = geo.transform_points(T, np.array([nas, lpa, rpa]))
        assert abs(h[0, 0]) < 1e-9 and abs(h[0, 2]) < 1e-9 and h[0, 1] > 0  # nasion on +y
        assert np.allclose(h[1:, 1:], 0, atol=1e-9) and h[1, 0] < h[2, 0]  # LPA, RPA on the x axis, in order


def _cfg(r, base, out, *extra):
    return compose(base + [f"out_dir={out}", *extra])


def test_reference_annotation_round_trips_through_mne(study, tmp_path):
    r, base = study
    ref_path = r / "annotations" / "reference.json"
    ref = json.loads(ref_path.read_text())
    want = np.array([[e["x"], e["y"], e["z"]] for e in ref["electrodes"]])
    made = export(_cfg(r, base, tmp_path, f"export.source={ref_path}"), progress=False)
    assert sorted(p.name for p in made) == ["coordsystem.json", "electrodes-dig.fif", "electrodes.elc", "electrodes.tsv"]
    # head_size=None: the measured positions as they are (MNE would rescale them onto a 95 mm sphere)
    elc = mne.channels.read_custom_montage(tmp_path / "electrodes.elc", head_size=None)
    pos = elc.get_positions()["ch_pos"]
    assert list(pos) == NAMES
    np.testing.assert_allclose(np.array([pos[n] for n in NAMES]) * 1000, want, atol=1e-3)
    dig = mne.channels.read_dig_fif(tmp_path / "electrodes-dig.fif").get_positions()
    np.testing.assert_allclose(np.array([dig["ch_pos"][n] for n in NAMES]) * 1000, want, atol=1e-3)
    # MNE reads the BIDS table too, numbers as written (their unit, mm, is in coordsystem.json)
    bids = mne.channels.read_custom_montage(tmp_path / "electrodes.tsv", head_size=None).get_positions()["ch_pos"]
    np.testing.assert_allclose(np.array([bids[n] for n in NAMES]), want, atol=1e-3)
    tsv = pd.read_csv(tmp_path / "electrodes.tsv", sep="\t")
    assert tsv["name"].tolist() == NAMES and list(tsv.columns[:4]) == ["name", "x", "y", "z"]
    np.testing.assert_allclose(tsv[["x", "y", "z"]].to_numpy(), want, atol=1e-3)
    coord = json.loads((tmp_path / "coordsystem.json").read_text())
    assert coord["EEGCoordinateSystem"] == "Other" and coord["EEGCoordinateUnits"] == "mm"
    assert "depth camera frame K" in coord["EEGCoordinateSystemDescription"]
    assert set(coord["AnatomicalLandmarkCoordinates"]) == {"NAS", "LPA", "RPA"}  # the simulated digitizer's


def _truth_head(cap, frame):
    """Electrodes in the head frame straight from the simulator's truth (no camera, no calibration)."""
    static = json.loads((cap / "truth" / "static.json").read_text())
    el_H = np.array(static["electrodes_H"])
    nas, lpa, rpa = np.array(static["fiducials_H"])
    return geo.transform_points(head_transform(nas, lpa, rpa), el_H)


def test_generated_labels_in_the_head_frame(study, tmp_path):
    """Labels of two test frames, exported in MNE's head frame (fiducials carried from the reference
    frame by eq. 1-2), agree with the simulator's truth and with each other within millimetres."""
    r, base = study
    src = r / "labels" / "test.parquet"
    got = []
    for frame in (1, 3):
        out = tmp_path / str(frame)
        export(_cfg(r, base, out, f"export.source={src}", f"export.frame={frame}", "export.frame_of_reference=head",
                    "export.formats=[fif,bids]"), progress=False)
        dig = mne.channels.read_dig_fif(out / "electrodes-dig.fif")
        pos = dig.get_positions()
        assert pos["coord_frame"] == "head"
        got.append(np.array([pos["ch_pos"][n] for n in NAMES]) * 1000)
        np.testing.assert_allclose(pos["nasion"][[0, 2]], 0, atol=1e-9)
        coord = json.loads((out / "coordsystem.json").read_text())
        assert coord["EEGCoordinateSystem"] == "CapTrak"
    truth = _truth_head(r / "capture" / "test", 1)
    # visible electrodes: the labels' own error (~3 mm) plus the calibration's
    assert np.linalg.norm(got[0] - truth, axis=1).mean() < 8.0
    assert np.linalg.norm(got[0] - got[1], axis=1).mean() < 8.0


def test_export_errors_name_the_problem(study, tmp_path):
    r, base = study
    with pytest.raises(ArtifactError, match="export.source: .*nowhere.json does not exist"):
        export(_cfg(r, base, tmp_path, f"export.source={tmp_path / 'nowhere.json'}"), progress=False)
    ref = json.loads((r / "annotations" / "reference.json").read_text())
    ref.pop("fiducials")
    no_fid = tmp_path / "reference.json"
    no_fid.write_text(json.dumps(ref))
    shutil.copy(r / "labels" / "test.parquet", tmp_path / "test.parquet")
    with pytest.raises(ArtifactError, match="no fiducials .* mark them with the annotation tool"):
        export(_cfg(r, base, tmp_path / "o", f"export.source={tmp_path / 'test.parquet'}", f"export.reference={no_fid}",
                    "export.frame_of_reference=head", f"export.capture_dir={r / 'capture' / 'test'}"), progress=False)
    pd.DataFrame({"frame": [0], "electrode": ["Fz"], "u": [1.0], "v": [2.0]}).to_csv(tmp_path / "p2d.csv", index=False)
    with pytest.raises(ArtifactError, match=r"missing column\(s\) \['x', 'y', 'z'\] \(export needs 3D positions"):
        export(_cfg(r, base, tmp_path / "o", f"export.source={tmp_path / 'p2d.csv'}"), progress=False)
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())
