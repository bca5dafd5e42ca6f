"""Localize on the simulator: frames registered from their depth and colour alone against the true poses,
the stage end to end on the generated labels (the fusion's floor) with its files, and bad input refused."""

import json
import shutil
import subprocess
import sys

import mne
import numpy as np
import pandas as pd
import pytest

from eegexp.artifacts import capture as cap
from eegexp.config.composition import compose
from eegexp.core import geometry as geo
from eegexp.core.data import to_array
from eegexp.core.io import write_png
from eegexp.localize.register import reference_index, register_frames, seed_poses
from eegexp.localize.settings import LocalizeSettings

NAMES = ["Fz", "FC1", "FC2", "C3", "Cz", "C4", "CPz", "Pz"]


def _truth_points(folder, frames):
    tr = cap.read_truth_electrodes(folder, ["frame", "electrode", "x", "y", "z", "u", "v"])
    return to_array(tr, frames, NAMES, ["x", "y", "z"])


def _true_T_M_K(folder, frames, ref):
    tp = cap.read_truth_poses(folder).set_index("frame")
    T_K_H = geo.pose_to_T(tp.loc[frames, ["K_x", "K_y", "K_z", "K_rx", "K_ry", "K_rz"]].to_numpy(float))
    return T_K_H[ref] @ geo.inv(T_K_H)


def test_frames_register_to_each_other_without_robot_poses(study, rng):
    """Noisy electrode points (2 mm per axis) seed the poses; the depth refines them: the head's points land
    where the true poses put them, 1.5 mm in the median frame (the seeds: 2.5), within 3 mm in every frame."""
    r, _ = study
    folder = r / "capture" / "train"
    session = cap.session_frames(folder)
    truth = _truth_points(folder, session.frames)
    noisy = truth + rng.normal(0, 2.0, truth.shape)
    poses = register_frames(session, noisy, LocalizeSettings(), progress=False)
    assert poses.reference == reference_index(noisy)
    want = _true_T_M_K(folder, session.frames, poses.reference)
    assert poses.accepted.sum() >= 0.75 * len(session.frames), poses.summary()
    seeds = seed_poses(noisy, poses.reference)

    def error(T):
        """Each frame's true electrodes carried into M by T and by the truth: the mean distance (mm), once the
        one rigid motion of M that fits all frames best is taken out (the head frame of the fused fiducials
        moves with M: only the frames' poses relative to each other matter)."""
        ok = np.flatnonzero(poses.accepted)
        a = np.stack([geo.transform_points(T[j], truth[j]) for j in ok])
        b = np.stack([geo.transform_points(want[j], truth[j]) for j in ok])
        G = geo.rigid_fit(a.reshape(-1, 3), b.reshape(-1, 3))
        return np.linalg.norm(geo.transform_points(G, a) - b, axis=-1).mean(1)

    err, err_seed = error(poses.T_M_K), error(seeds)
    assert np.median(err) < 1.5 and err.max() < 3.0 and np.median(err) < 0.7 * np.median(err_seed), (err, err_seed)


def _cfg(base, out, *extra):
    return compose(base + [f"out_dir={out}", *extra])


@pytest.fixture(scope="module")
def labels_montage(study, tmp_path_factory):
    """The train session's montage from its generated labels, registered from the images (subject 07), made
    once for the tests that compare with it."""
    from eegexp.stages.localize import run

    r, base = study
    out = tmp_path_factory.mktemp("labels_montage")
    run(_cfg(base, out, "localize.source=labels", f"localize.input={r / 'capture' / 'train'}", "localize.subject=07"),
        progress=False)
    return out


def test_the_labels_carry_the_fiducials(study):
    """NAS, LPA, RPA after the electrodes in every frame: eq. (1)-(2) of the reference's fiducials, their pixels
    projected; the datasets learn them, in the electrodes' crop."""
    from eegexp.artifacts.annotations import fiducials_of, read_reference_json
    from eegexp.artifacts.calibration import read_handeye
    from eegexp.labels.transfer import transfer_labels

    r, _ = study
    lab = pd.read_parquet(r / "labels" / "train.parquet")
    assert lab["electrode"].unique().tolist() == [*NAMES, "NAS", "LPA", "RPA"]
    ref = read_reference_json(r / "annotations" / "reference.json")
    fid = np.array(list(fiducials_of(ref).values()))
    session = cap.session_frames(r / "capture" / "train")
    T_R_K, _ = read_handeye(r / "calibration" / "handeye.json")
    want = transfer_labels(session.pose_of(ref["frame"], "reference"), T_R_K, fid, session.T_R_EF)
    got = to_array(lab, session.frames, ["NAS", "LPA", "RPA"], ["x", "y", "z"])
    np.testing.assert_allclose(got, want, atol=1e-6)
    uv = to_array(lab, session.frames, ["NAS", "LPA", "RPA"], ["u", "v"])
    np.testing.assert_allclose(uv, session.camera.depth.project(want.reshape(-1, 3)).reshape(uv.shape), atol=1e-6)
    meta = json.loads((r / "dataset" / "train" / "meta.json").read_text())
    assert meta["electrodes"] == [*NAMES, "NAS", "LPA", "RPA"]
    el = lab[lab["electrode"].isin(NAMES)]
    b = meta["crop_box"]
    assert b["u0"] == max(int(np.floor(el["u"].min())) - 10, 0)  # the electrodes' window (the tiny margin)


def test_localize_the_generated_labels_end_to_end(labels_montage):
    """The stage on a session's generated labels, no robot pose: the head frame from the fused fiducials, the
    files read back by MNE, and a montage as close to the truth as one frame's labels are (their own error,
    from the calibration and the click, 3 mm here: what the fusion and the registration add is small)."""
    tmp_path = labels_montage
    rec = json.loads((tmp_path / "montage.json").read_text())
    assert rec["frame"] == "head" and rec["registered"] >= 9 and rec["source"] == "labels"
    assert rec["fiducials_from"] == "of the generated labels and fused"
    acc = json.loads((tmp_path / "accuracy.json").read_text())
    assert acc["electrodes"]["mean"] < acc["one_frame"]["mean"] + 0.5 < 6.0, acc
    assert set(acc["fiducials"]) == {"NAS", "LPA", "RPA"} and acc["head_frame"]["rotation_deg"] < 5.0, acc
    # against the montage's own electrodes (aligned to the truth): the labels' fiducials as they are, 1.6-2.5 mm
    # off here, the head frame half a degree
    assert set(acc["fiducials_to_electrodes"]) == {"NAS", "LPA", "RPA"}, acc
    assert max(acc["fiducials_to_electrodes"].values()) < 4.0 and acc["head_frame_to_electrodes"]["rotation_deg"] < 2.0, acc
    table = pd.read_csv(tmp_path / "montage.csv")
    assert table["name"].tolist() == [*NAMES, "NAS", "LPA", "RPA"] and (table["n_views"] >= 3).all()
    el = table[table["kind"] == "electrode"]
    fid = table.set_index("name").loc[["NAS", "LPA", "RPA"], ["x", "y", "z"]].to_numpy()
    assert abs(fid[0, 0]) < 1e-6 and abs(fid[0, 2]) < 1e-6 and np.allclose(fid[1:, 1:], 0, atol=1e-6)  # CapTrak
    tsv = tmp_path / "bids" / "sub-07" / "eeg" / "sub-07_space-CapTrak_electrodes.tsv"
    coord = json.loads(tsv.with_name("sub-07_space-CapTrak_coordsystem.json").read_text())
    assert coord["EEGCoordinateSystem"] == "CapTrak" and coord["EEGCoordinateUnits"] == "mm"
    assert "fused" in coord["EEGCoordinateProcessingDescription"]
    np.testing.assert_allclose([coord["AnatomicalLandmarkCoordinates"][n] for n in ("NAS", "LPA", "RPA")], fid,
                               atol=1e-3)
    pos = mne.channels.read_custom_montage(tsv, head_size=None).get_positions()["ch_pos"]
    np.testing.assert_allclose([pos[n] for n in NAMES], el[["x", "y", "z"]].to_numpy(), atol=1e-3)
    for name in ("montage.elc", "montage.sfp"):
        mont = mne.channels.read_custom_montage(tmp_path / name, head_size=None).get_positions()
        assert list(mont["ch_pos"]) == NAMES and mont["nasion"] is not None
    dig = mne.channels.read_dig_fif(tmp_path / "montage-dig.fif").get_positions()
    assert dig["coord_frame"] == "head"
    np.testing.assert_allclose(np.array([dig["ch_pos"][n] for n in NAMES]) * 1000, el[["x", "y", "z"]].to_numpy(),
                               atol=1e-3)
    assert (tmp_path / "montage.png").stat().st_size > 10_000 and "| Fz |" in (tmp_path / "montage.md").read_text()
    reg = pd.read_csv(tmp_path / "registration.csv")
    assert len(reg) == 12 and reg["accepted"].sum() == rec["registered"]


def _cli(base, out, *extra):
    return subprocess.run([sys.executable, "-m", "eegexp", "localize", *base, f"out_dir={out}", *extra],
                          capture_output=True, text=True)


@pytest.mark.parametrize("case", ["too_few_frames", "no_depth", "no_fiducials", "marked_without_marks"])
def test_a_session_that_cannot_be_registered_is_one_line(study, tmp_path, case):
    r, base = study
    folder = r / "capture" / "test"
    extra = ["localize.source=labels", f"localize.labels={r / 'labels' / 'test.parquet'}"]
    if case == "too_few_frames":
        extra += [f"localize.input={folder}", "localize.frames=[0,1]"]
        want = "2 frame(s); a montage needs at least localize.method.min_frames=3"
    elif case == "no_fiducials":  # labels without them, and the head frame required
        lab = pd.read_parquet(r / "labels" / "test.parquet")
        lab[lab["electrode"].isin(NAMES)].to_parquet(tmp_path / "test.parquet")
        extra = ["localize.source=labels", f"localize.labels={tmp_path / 'test.parquet'}", f"localize.input={folder}",
                 "localize.fiducials=head"]
        want = "has no fiducials (NAS, LPA, RPA; made with labels.fiducials=false) and no localize.fiducials_file"
    elif case == "marked_without_marks":
        extra += [f"localize.input={folder}", "localize.fiducials=marked"]
        want = "localize.fiducials=marked: no localize.fiducials_file"
    else:  # the session's depth images all empty
        blind = tmp_path / "blind"
        shutil.copytree(folder, blind, ignore=shutil.ignore_patterns("truth"))
        for f in cap.frame_ids(blind):
            write_png(blind / "frames" / f"{f:06d}_depth.png", np.zeros_like(cap.read_depth(blind, f)))
        extra += [f"localize.input={blind}"]
        want = "no depth around the head"
    out = tmp_path / "out"
    p = _cli(base, out, *extra)
    assert p.returncode == 1, p.stdout + p.stderr
    err = p.stderr.strip().splitlines()
    assert len(err) == 1 and want in err[0], p.stderr
    assert not [p for p in out.rglob("*") if p.is_file() and ".hydra" not in p.parts]  # nothing but Hydra's record


def test_the_head_frame_from_fiducials_marked_on_one_frame(study, tmp_path, labels_montage):
    """Points without fiducials take the head frame from an annotation of one frame of the session (the
    reference annotation's NAS, LPA, RPA, carried by that frame's registration): the electrodes land where
    the fused fiducials' head frame puts them, to within the fiducials' own difference."""
    from eegexp.stages.localize import run

    r, base = study
    lab = pd.read_parquet(r / "labels" / "train.parquet")
    lab[lab["electrode"].isin(NAMES)].to_parquet(tmp_path / "train.parquet")
    common = ["localize.source=labels", f"localize.input={r / 'capture' / 'train'}"]
    run(_cfg(base, tmp_path / "clicked", *common, f"localize.labels={tmp_path / 'train.parquet'}",
             f"localize.fiducials_file={r / 'annotations' / 'reference.json'}"), progress=False)
    rec = json.loads((tmp_path / "clicked" / "montage.json").read_text())
    ref = json.loads((r / "annotations" / "reference.json").read_text())
    assert rec["frame"] == "head" and rec["fiducials_from"] == f"marked on frame {ref['frame']}"
    a, b = (pd.read_csv(d / "montage.csv").set_index("name") for d in (tmp_path / "clicked", labels_montage))
    d = np.linalg.norm(a.loc[NAMES, ["x", "y", "z"]].to_numpy() - b.loc[NAMES, ["x", "y", "z"]].to_numpy(), axis=1)
    assert d.max() < 3.0, d
    assert (a.loc[["NAS", "LPA", "RPA"], "n_views"] == 0).all()  # marked, not fused


@pytest.mark.parametrize("registration", ["flange", "truth"])
def test_flange_seeds_and_true_poses_give_the_same_montage(study, tmp_path, registration, labels_montage):
    """Seeded by the rig's flange poses (and the calibration), or given the simulator's true poses, the labels'
    montage is the one the images alone give, to a millimetre."""
    from eegexp.stages.localize import run

    r, base = study
    common = ["localize.source=labels", f"localize.input={r / 'capture' / 'train'}"]
    run(_cfg(base, tmp_path / registration, *common, f"localize.registration={registration}"), progress=False)
    rec = json.loads((tmp_path / registration / "montage.json").read_text())
    assert rec["registration"] == registration and rec["frame"] == "head"
    a, b = (pd.read_csv(d / "montage.csv").set_index("name") for d in (labels_montage, tmp_path / registration))
    d = np.linalg.norm(a.loc[NAMES, ["x", "y", "z"]].to_numpy() - b.loc[NAMES, ["x", "y", "z"]].to_numpy(), axis=1)
    assert np.median(d) < 1.0 and d.max() < 2.5, d


def test_a_networks_errors_are_taken_out_by_the_domes_the_frames_show(study, rng):
    """Predictions as a learn-scale network makes them (each frame's electrodes off by a rigid error of 15-25 mm
    and 4 mm noise, the fiducials with them): matched to the domes, registered and fused, the montage's shape
    is within 3 mm of the truth and its fiducials move with each frame's correction."""
    from eegexp.localize.montage import localize

    r, _ = study
    folder = r / "capture" / "train"
    session = cap.session_frames(folder)
    truth = _truth_points(folder, session.frames)
    static = json.loads((folder / "truth" / "static.json").read_text())
    tp = cap.read_truth_poses(folder).set_index("frame")
    T_K_H = geo.pose_to_T(tp.loc[session.frames, ["K_x", "K_y", "K_z", "K_rx", "K_ry", "K_rz"]].to_numpy(float))
    fid = geo.transform_points(T_K_H, np.broadcast_to(np.asarray(static["fiducials_H"]), (len(T_K_H), 3, 3)))
    pts = np.concatenate([truth, fid], axis=1)
    for j in range(len(pts)):  # a frame's common error, then each point's own
        off = geo.make_T(geo.rotvec_to_matrix(rng.normal(0, 0.05, 3)), rng.uniform(15, 25) * rng.normal(size=3) / np.sqrt(3))
        c = pts[j].mean(0)
        pts[j] = geo.transform_points(off, pts[j] - c) + c + rng.normal(0, 4.0, pts[j].shape)
    m = localize(session, pts, [*NAMES, "NAS", "LPA", "RPA"], LocalizeSettings(), snap=True, progress=False)
    assert m.frame == "head" and m.poses.accepted.sum() >= 9, m.poses.summary()
    ref = m.poses.reference
    want = geo.transform_points(m.T_frame_M, truth[ref])  # the truth in M is K of the reference frame
    from eegexp.localize.fuse import rigid_residuals

    assert np.nanmean(rigid_residuals(m.points, want)) < 3.0
    one = geo.transform_points(m.T_frame_M, pts[ref, :8])
    assert np.nanmean(rigid_residuals(one, want)) > 4.0  # what the fusion improved on
    # the blobs found while the prediction had each frame's images (eegexp localize's way) give the same montage
    from eegexp.stages.localize import blob_finder

    find = blob_finder([*NAMES, "NAS", "LPA", "RPA"], session, LocalizeSettings())
    blobs = [find(session.load_depth(int(f)), session.load_color(int(f)), p) for f, p in zip(session.frames, pts)]
    assert all(b is not None and len(b) >= 7 for b in blobs)  # the 8 domes, less one where a frame hides it
    again = localize(session, pts, [*NAMES, "NAS", "LPA", "RPA"], LocalizeSettings(), snap=True, progress=False,
                     blobs=blobs)
    # (to the last bits of Open3D's threaded registration, which differ between two runs of either)
    np.testing.assert_allclose(again.points, m.points, atol=1e-6)
    np.testing.assert_allclose(again.views_M, m.views_M, atol=1e-6)
    assert np.array_equal(np.isnan(again.views_M), np.isnan(m.views_M))  # the same views snapped and kept


def test_a_recording_without_robot_poses_gives_the_same_montage(study, tmp_path, labels_montage):
    """A handheld camera's recording (camera.json and the frames' PNGs, no frames.csv): the montage the rig's
    session gives, which never used its poses; asking for the flange poses is one line."""
    from eegexp.stages.localize import run

    r, base = study
    rec = tmp_path / "rec"
    shutil.copytree(r / "capture" / "train" / "frames", rec / "frames")
    shutil.copy(r / "capture" / "train" / "camera.json", rec / "camera.json")
    labels = f"localize.labels={r / 'labels' / 'train.parquet'}"
    run(_cfg(base, tmp_path / "a", "localize.source=labels", labels, f"localize.input={rec}", "localize.subject=07"),
        progress=False)
    pd.testing.assert_frame_equal(pd.read_csv(tmp_path / "a" / "montage.csv"), pd.read_csv(labels_montage / "montage.csv"))
    assert not (tmp_path / "a" / "accuracy.json").exists()  # no truth beside a recording
    p = _cli(base, tmp_path / "c", "localize.source=labels", labels, f"localize.input={rec}",
             "localize.registration=flange")
    assert p.returncode == 1 and p.stderr.strip().splitlines()[-1].endswith(
        "has no flange poses (a recording without frames.csv); localize.registration=images registers it from the "
        "images"), p.stderr


FACE_LIMITS = "[45,45,45]"  # views that reach the face and the ears (the study's sessions look at the cap)


@pytest.fixture(scope="module")
def face_session(study, tmp_path_factory):
    """A 16-frame session of the study's phantom with wider views (45 degrees a side), where the nasion and
    each ear are seen in some frame; its true electrodes as the points to localize, without fiducials."""
    from eegexp.stages.capture import capture

    r, base = study
    folder = tmp_path_factory.mktemp("face") / "face"
    capture(_cfg(base, folder, "session=test", "capture.sessions.test.n_frames=16",
                 f"capture.sessions.test.orientation_limits_deg={FACE_LIMITS}",
                 f"rig.limits.orientation.limits_deg={FACE_LIMITS}"), progress=False)
    tr = cap.read_truth_electrodes(folder, ["frame", "electrode", "x", "y", "z", "visible"])
    points = folder.parent / "points.parquet"
    tr[tr["visible"].astype(bool)].drop(columns="visible").to_parquet(points)
    return folder, points


def seen_fiducials(capture_dir):
    """For each fiducial, a frame where the camera sees it (the depth where camera.json projects its true
    point within 3 mm of its true depth; a frame of its own where there is one), that pixel and its point in
    K as the simulated digitizer gives it."""
    from eegexp.capture.sim.annotator import reference_fiducials

    s = cap.CaptureDir(capture_dir)
    camera, found = cap.read_camera(s), {}
    static = cap.read_truth_static(s)
    poses = cap.poses(cap.read_truth_poses(s).set_index("frame").loc[cap.frame_ids(s)].reset_index(), "K_")
    for frame, T_K_H in zip(cap.frame_ids(s), poses):
        depth = cap.read_depth(s, frame, camera)
        true_K = geo.transform_points(T_K_H, np.asarray(static["fiducials_H"], dtype=float))
        for f, p, (u, v) in zip(reference_fiducials(capture_dir, frame), true_K, camera.depth.project(true_K)):
            ui, vi = int(round(u)), int(round(v))
            taken = frame in {g for g, *_ in found.values()}
            if f["name"] in found or taken or not (0 <= ui < depth.shape[1] and 0 <= vi < depth.shape[0]):
                continue
            if abs(float(depth[vi, ui]) - p[2]) < 3.0:
                found[f["name"]] = (frame, float(u), float(v), np.array([f["x"], f["y"], f["z"]]))
    return found


def test_the_head_frame_from_fiducials_marked_in_the_annotation_tool(study, face_session, tmp_path):
    """``annotate_ui.mode=fiducials``: NAS, LPA and RPA each marked in a frame where it is seen (nothing else
    is asked for; a restarted session continues); fiducials.json, written once all three are
    marked, gives the montage of points without fiducials its head frame, each fiducial carried by its own
    frame's registration: the head frame within the clicks' error of the truth's."""
    from eegexp.annotation.session import AnnotationSession, BadRequest
    from eegexp.artifacts.annotations import read_fiducial_marks
    from eegexp.stages.localize import run

    r, base = study
    folder, points = face_session
    seen = seen_fiducials(folder)
    assert set(seen) == {"NAS", "LPA", "RPA"} and len({f for f, *_ in seen.values()}) == 3, seen
    out = tmp_path / "fiducials.json"
    s = AnnotationSession(folder, out, "fiducials", NAMES, 3)
    assert s.names == ["NAS", "LPA", "RPA"] and s.summary()["spans_frames"]
    with pytest.raises(BadRequest, match="'Fz' is not on the cap"):
        s.mark(seen["NAS"][0], "Fz", *seen["NAS"][1:3])  # the fiducials only
    for name in ("NAS", "LPA"):
        frame, u, v, _ = seen[name]
        s.skip(frame, "RPA")  # not seen here: marked in another frame
        s.mark(frame, name, u, v)
    assert not out.exists()  # two of three
    s = AnnotationSession(folder, out, "fiducials", NAMES, 3)  # the server restarted: nothing lost
    frame, u, v, _ = seen["RPA"]
    s.mark(frame, "RPA", u, v)
    marks = read_fiducial_marks(out)
    for name, (frame, *_, truth) in seen.items():
        [(fr, p)] = marks[name]
        assert fr == frame and np.linalg.norm(p - truth) < 3.0, (name, marks[name], truth)

    run(_cfg(base, tmp_path / "montage", "localize.source=labels", f"localize.input={folder}",
             f"localize.labels={points}", f"localize.fiducials_file={out}", "localize.fiducials=head"), progress=False)
    rec = json.loads((tmp_path / "montage" / "montage.json").read_text())
    assert rec["frame"] == "head"
    assert rec["fiducials_from"] == "marked on frames " + ", ".join(f"{seen[n][0]} ({n})" for n in ("NAS", "LPA", "RPA"))
    acc = json.loads((tmp_path / "montage" / "accuracy.json").read_text())
    # the clicks' 3D points, through the depth, are 2-3 mm off; the head frame 1-2 degrees, the shape exact
    assert max(acc["fiducials"].values()) < 3.5 and acc["head_frame"]["rotation_deg"] < 2.5, acc
    assert acc["electrodes"]["rigid_mean"] < 1.0 and acc["electrodes"]["mean"] < 3.0, acc

    # points with fiducials of their own (here: the truth's, 6 mm off) take the marks' head frame where
    # localize.fiducials=marked: the same montage as the points without them
    tr = cap.read_truth_electrodes(folder, ["frame", "electrode", "x", "y", "z", "visible"])
    own = pd.concat([pd.read_parquet(points), *(tr[tr.electrode == "Cz"].assign(electrode=n, z=lambda t: t.z + 6.0)
                                                 for n in ("NAS", "LPA", "RPA"))])
    own[["frame", "electrode", "x", "y", "z"]].to_parquet(tmp_path / "own.parquet")
    run(_cfg(base, tmp_path / "marked", "localize.source=labels", f"localize.input={folder}",
             f"localize.labels={tmp_path / 'own.parquet'}", f"localize.fiducials_file={out}", "localize.fiducials=marked"),
        progress=False)
    a, b = (pd.read_csv(d / "montage.csv").set_index("name") for d in (tmp_path / "montage", tmp_path / "marked"))
    assert np.abs(a.loc[NAMES, ["x", "y", "z"]].to_numpy() - b.loc[NAMES, ["x", "y", "z"]].to_numpy()).max() < 1e-6
    assert json.loads((tmp_path / "marked" / "montage.json").read_text())["fiducials_from"] == rec["fiducials_from"]
