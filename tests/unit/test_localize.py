"""The fusion of many views into one montage, and the files a montage is written to, read back by MNE."""

import json

import mne
import numpy as np
import pandas as pd
import pytest

from eegexp.core import geometry as geo
from eegexp.formats import Extra, bids_folder, bids_label, bids_stem, write_bids, write_dig, write_elc, write_sfp
from eegexp.localize.fuse import fiducial_errors, fuse_views, rigid_residuals, to_model_frame
from eegexp.localize.register import reference_index, seed_poses

NAMES = ["Fz", "FC1", "FC2", "C3", "Cz", "C4", "CPz", "Pz"]


def _head(rng, n=8):
    d = rng.normal(size=(n, 3))
    d[:, 2] = np.abs(d[:, 2]) + 0.3  # the upper half of a head of radius ~90 mm
    return 90.0 * d / np.linalg.norm(d, axis=1, keepdims=True)


def _poses(rng, F):
    return np.stack([geo.make_T(geo.rotvec_to_matrix(rng.normal(0, 0.3, 3)), rng.normal(0, 40, 3) + [0, 0, 600])
                     for _ in range(F)])


def test_fusion_recovers_known_electrodes_within_the_noise(rng):
    """Noisy views of known electrodes from known poses: the fused points within the error the noise allows,
    the spread the noise's, and a wild view rejected."""
    truth = _head(rng)
    F, sigma = 40, 1.5
    T_K_M = _poses(rng, F)
    pts_K = geo.transform_points(T_K_M, np.broadcast_to(truth, (F, *truth.shape))) + rng.normal(0, sigma, (F, len(truth), 3))
    pts_K[7, 2] += [25.0, -30.0, 10.0]  # one wild view of FC2
    views = to_model_frame(pts_K, geo.inv(T_K_M), np.ones((F, len(truth)), bool))
    f = fuse_views(views, inlier_k=3.0, inlier_min_mm=3.0)
    err = np.linalg.norm(f.points - truth, axis=1)
    # the mean of ~40 views: per axis sigma / sqrt(40); the 3D error's expectation ~ 1.6 sigma / sqrt(40) = 0.38
    assert err.max() < 4 * sigma / np.sqrt(F) * np.sqrt(3)
    assert not f.kept[7, 2] and f.n_rejected[2] >= 1 and f.n_views[2] <= F - 1
    assert np.all(np.abs(f.spread_mm / (sigma * np.sqrt(3)) - 1) < 0.25)  # the RMS 3D spread of sigma per axis
    assert np.all(f.ci95_mm > err * 0.3) and np.all(f.ci95_mm < 2.0)


def test_fusion_without_the_cut_is_pulled_by_the_outlier(rng):
    """The same scene, the cut made wide: the wild view moves FC2 by about its share, which the robust cut avoids."""
    truth = _head(rng)
    views = truth[None] + rng.normal(0, 1.0, (20, len(truth), 3))
    views[3, 2] += 200.0
    wide = fuse_views(views, inlier_k=1e6, inlier_min_mm=1e6)
    robust = fuse_views(views, inlier_k=3.0, inlier_min_mm=3.0)
    assert np.linalg.norm(wide.points[2] - truth[2]) > 5.0
    assert np.linalg.norm(robust.points[2] - truth[2]) < 1.0


def test_missing_views_are_counted_not_invented(rng):
    views = np.full((6, 2, 3), np.nan)
    views[:2, 0] = [[1.0, 2.0, 3.0], [1.2, 2.0, 3.0]]
    f = fuse_views(views, 3.0, 3.0)
    assert f.n_views.tolist() == [2, 0] and np.isnan(f.points[1]).all() and np.isfinite(f.points[0]).all()


def test_seed_poses_from_predictions_ignore_a_bad_electrode(rng):
    truth = _head(rng)
    T_K_M = _poses(rng, 5)
    pts = geo.transform_points(T_K_M, np.broadcast_to(truth, (5, *truth.shape))) + rng.normal(0, 0.5, (5, len(truth), 3))
    pts[2, 4] += 40.0  # one badly predicted electrode
    pts[4, :6] = np.nan  # a frame with two electrodes only: no seed
    ref = reference_index(pts)
    assert ref in (1, 2)  # complete, nearest the middle
    T = seed_poses(pts, ref)
    want = T_K_M[ref] @ geo.inv(T_K_M)
    for j in (0, 1, 2, 3):  # where each puts the head's points (a pose's origin is the camera's, 600 mm away)
        d = np.linalg.norm(geo.transform_points(T[j], pts[j]) - geo.transform_points(want[j], pts[j]), axis=1)
        assert d.max() < 2.5, (j, d)
    assert np.isnan(T[4]).all()


def test_rigid_residuals_remove_the_frame_error(rng):
    truth = _head(rng)
    moved = geo.transform_points(geo.make_T(geo.rotvec_to_matrix([0.1, 0, 0.05]), [5, -3, 2]), truth)
    assert np.linalg.norm(moved - truth, axis=1).mean() > 5
    assert np.nanmax(rigid_residuals(moved, truth)) < 1e-6


def test_a_montage_off_in_m_as_a_whole_has_its_fiducials_right_against_its_electrodes(rng):
    """The whole montage 2 degrees and 3 mm off in M: its fiducials are millimetres off there, its head frame
    as much, yet against its electrodes they are right; then one ear moved 2 mm against the electrodes is 2 mm off."""
    el = _head(rng)
    fid = {"NAS": np.array([0.0, 95.0, 0.0]), "LPA": np.array([-75.0, 0.0, 0.0]), "RPA": np.array([75.0, 0.0, 0.0])}
    T_true = geo.head_transform(fid["NAS"], fid["LPA"], fid["RPA"])
    off = geo.make_T(geo.rotvec_to_matrix(np.deg2rad([2.0, 0.0, 0.0])), [0.0, 3.0, 0.0])
    fid_m = {n: geo.transform_points(off, p) for n, p in fid.items()}
    el_m = geo.transform_points(off, el)

    def errors(f):
        return fiducial_errors(el_m, el, f, fid, geo.head_transform(f["NAS"], f["LPA"], f["RPA"]), T_true)

    e = errors(fid_m)
    assert e["fiducials"]["LPA"] > 2.5 and e["head_frame"]["rotation_deg"] == pytest.approx(2.0, abs=1e-6)
    assert max(e["fiducials_to_electrodes"].values()) < 1e-6
    assert e["head_frame_to_electrodes"]["rotation_deg"] < 1e-4 and e["head_frame_to_electrodes"]["offset_mm"] < 1e-6
    up = {**fid_m, "LPA": fid_m["LPA"] + off[:3, :3] @ [0.0, 0.0, 2.0]}  # 2 mm up, in the montage's own frame
    e = errors(up)
    assert e["fiducials_to_electrodes"]["LPA"] == pytest.approx(2.0, abs=1e-6)
    assert e["fiducials_to_electrodes"]["RPA"] < 1e-6
    # the ears' line tilted by 2 mm over 150 mm (about y), and the nasion's 95 mm line from the origin, 1 mm
    # higher now, by 1 mm (about x): the head frame turns by both
    tilt = np.hypot(np.degrees(np.arctan2(2.0, 150.0)), np.degrees(np.arctan2(1.0, 95.0)))
    assert e["head_frame_to_electrodes"]["rotation_deg"] == pytest.approx(tilt, rel=0.01)
    assert e["head_frame_to_electrodes"]["offset_mm"] == pytest.approx(1.0, abs=1e-3)  # the foot of the nasion on the line
    # a montage in K (no head frame): the aligned figures are not given
    assert "fiducials_to_electrodes" not in fiducial_errors(el_m, el, fid_m, fid, np.eye(4), T_true, head=False)


def test_montage_files_read_back_by_mne(tmp_path, rng):
    """.elc, .sfp, -dig.fif and the BIDS table read back by MNE: names and positions as written; the BIDS
    names carry the entities, the sidecars describe the extra columns and the processing."""
    xyz = _head(rng)
    fid = {"NAS": np.array([0.0, 95.0, 0.0]), "LPA": np.array([-75.0, 0.0, 0.0]), "RPA": np.array([75.0, 0.0, 0.0])}
    folder = bids_folder(tmp_path / "bids", "07", "a1")
    folder.mkdir(parents=True)
    stem = bids_stem("07", "a1", "CapTrak")
    assert folder == tmp_path / "bids" / "sub-07" / "ses-a1" / "eeg" and stem == "sub-07_ses-a1_space-CapTrak"
    extra = {"n_views": Extra(np.arange(len(NAMES)), "views kept"), "spread": Extra(np.full(len(NAMES), 1.25), "RMS", "mm")}
    made = write_bids(folder / f"{stem}_electrodes.tsv", folder / f"{stem}_coordsystem.json", NAMES, xyz, "head",
                      "CapTrak", fid, extra, "fused over 8 frames")
    assert [p.name for p in made] == [f"{stem}_electrodes.tsv", f"{stem}_electrodes.json", f"{stem}_coordsystem.json"]
    tsv = pd.read_csv(made[0], sep="\t")
    assert tsv.columns.tolist() == ["name", "x", "y", "z", "type", "material", "n_views", "spread"]
    assert json.loads(made[1].read_text())["spread"] == {"Description": "RMS", "Units": "mm"}
    coord = json.loads(made[2].read_text())
    assert coord["EEGCoordinateSystem"] == "CapTrak" and coord["EEGCoordinateProcessingDescription"] == "fused over 8 frames"
    bids = mne.channels.read_custom_montage(made[0], head_size=None).get_positions()["ch_pos"]
    np.testing.assert_allclose(np.array([bids[n] for n in NAMES]), xyz, atol=1e-3)
    for path, writer in ((tmp_path / "m.elc", write_elc), (tmp_path / "m.sfp", write_sfp)):
        writer(path, NAMES, xyz, fid)
        mont = mne.channels.read_custom_montage(path, head_size=None)
        pos = mont.get_positions()
        scale = 1000.0 if path.suffix == ".elc" else 1.0  # .elc: MNE converts mm to m; .sfp has no unit
        assert list(pos["ch_pos"]) == NAMES
        np.testing.assert_allclose(np.array([pos["ch_pos"][n] for n in NAMES]) * scale, xyz, atol=1e-3)
        np.testing.assert_allclose(pos["nasion"] * scale, fid["NAS"], atol=1e-3)
        np.testing.assert_allclose(pos["lpa"] * scale, fid["LPA"], atol=1e-3)
        np.testing.assert_allclose(pos["rpa"] * scale, fid["RPA"], atol=1e-3)
    write_dig(tmp_path / "m-dig.fif", NAMES, xyz, fid, True)
    dig = mne.channels.read_dig_fif(tmp_path / "m-dig.fif").get_positions()
    assert dig["coord_frame"] == "head" and list(dig["ch_pos"]) == NAMES
    np.testing.assert_allclose(np.array([dig["ch_pos"][n] for n in NAMES]) * 1000, xyz, atol=1e-3)
    np.testing.assert_allclose(dig["nasion"] * 1000, fid["NAS"], atol=1e-3)


def test_bids_labels_are_letters_and_digits():
    assert bids_label("sub07", "localize.subject") == "sub07"
    with pytest.raises(Exception, match="localize.subject: 'sub_07' is not a BIDS label"):
        bids_label("sub_07", "localize.subject")


def test_a_point_seen_in_too_few_views_is_named_with_its_count():
    from eegexp.core.errors import ArtifactError
    from eegexp.localize.montage import check_views

    views = np.full((10, 2, 3), np.nan)
    views[:, 0] = 1.0  # Fz: in all ten frames
    views[:1, 1] = 2.0  # LPA: in one
    f = fuse_views(views, 3.0, 3.0)
    check_views(["Fz"], fuse_views(views[:, :1], 3.0, 3.0), 3, 10, "s")
    with pytest.raises(ArtifactError, match=r"^s: LPA \(1 view\) seen in fewer than localize.method.min_views=3 of the "
                                            r"10 registered frames"):
        check_views(["Fz", "LPA"], f, 3, 10, "s")


def test_triangulation_finds_the_point_the_rays_see_and_drops_a_stray_ray(rng):
    X = np.array([10.0, -20.0, 700.0])
    origins = rng.normal(0, 150, (12, 3))
    d = X - origins + rng.normal(0, 0.5, (12, 3))  # a pixel's noise: rays that miss by about a millimetre
    d[4] = [1.0, 0.0, 0.0]  # one ray elsewhere
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    from eegexp.localize.fuse import triangulate

    P, n, rej, rms, ci = triangulate(origins, d, 3.0, 3.0)
    assert np.linalg.norm(P - X) < 2.0 and n == 11 and rej == 1 and rms < 3.0
    assert np.isnan(triangulate(origins[:1], d[:1], 3.0, 3.0)[0]).all()  # one ray fixes no point


def test_a_constellation_matches_its_domes_through_a_common_offset(rng):
    """Predictions off by a rigid 20 mm (a network's typical error) and noise find their own domes, one to one;
    a dome the frame does not show leaves its electrode unmatched, a stray light blob takes none."""
    from eegexp.localize.snap import match_constellation

    truth = _head(rng) + [0, 0, 700]
    T = geo.make_T(geo.rotvec_to_matrix([0.0, 0.0, 0.1]), [20.0, -8.0, 5.0])
    pred = geo.transform_points(T, truth) + rng.normal(0, 3.0, truth.shape)
    blobs = np.vstack([np.delete(truth, 5, axis=0), [[300.0, 300.0, 700.0]]])  # C4 hidden, a lamp in view
    got, fit = match_constellation(pred, blobs, 25.0)
    assert np.isnan(got[5]).all() and fit is not None
    np.testing.assert_allclose(np.delete(got, 5, axis=0), np.delete(truth, 5, axis=0))


def test_a_networks_constant_fiducial_error_is_measured_on_labelled_frames_and_taken_out(rng):
    """A "network" whose fiducials are off by the same vector in the head's frame in every frame, its whole
    prediction of a frame also moved rigidly a little and noisy: the offsets measured on labelled frames are
    that vector within the noise, and added to a new session's fused fiducials they put them back."""
    from eegexp.localize.fiducials import apply_offsets, learn_offsets

    el_H = _head(rng)
    fid_H = np.array([[0.0, 95.0, -10.0], [-75.0, 0.0, -30.0], [75.0, 0.0, -30.0]])  # NAS, LPA, RPA
    bias_H = np.array([[1.0, -2.0, 6.0], [3.0, 1.0, 7.0], [-3.0, 1.0, 7.0]])  # the network's, in H
    pts_H = np.vstack([el_H, fid_H])
    el, fi = list(range(8)), [8, 9, 10]

    def frame(T_K_H, noise=0.5):
        truth = geo.transform_points(T_K_H, pts_H)
        wrong = geo.transform_points(T_K_H, np.vstack([el_H, fid_H + bias_H]))
        jitter = geo.make_T(geo.rotvec_to_matrix(rng.normal(0, 0.01, 3)), rng.normal(0, 2.0, 3))
        return geo.transform_points(jitter, wrong) + rng.normal(0, noise, wrong.shape), truth

    poses = _poses(rng, 30)
    pred, labels = map(np.stack, zip(*(frame(T) for T in poses)))
    pred[3, 2] = np.nan  # a frame with an electrode unpredicted: left out
    off = learn_offsets(pred, labels, el, fi)
    assert off.n_frames == 29 and off.reference.shape == (8, 3)
    # the offsets are -bias, in the frame of the first frame's labelled electrodes (K of frame 0)
    expect = -bias_H @ poses[0][:3, :3].T
    np.testing.assert_allclose(off.offsets, expect, atol=1.0)
    assert (off.spread_mm < 3.0).all()
    # a new session: its fused electrodes and (wrong) fiducials in another frame M
    T_M_H = _poses(rng, 1)[0]
    fused_el = geo.transform_points(T_M_H, el_H)
    fused_fid = geo.transform_points(T_M_H, fid_H + bias_H)
    fixed = apply_offsets(fused_el, fused_fid, off)
    assert np.linalg.norm(fixed - geo.transform_points(T_M_H, fid_H), axis=1).max() < 1.0
    unseen = fused_el.copy()
    unseen[5] = np.nan  # an electrode no view kept: the fit onto the reference without it
    np.testing.assert_allclose(apply_offsets(unseen, fused_fid, off), fixed, atol=1e-6)
    with pytest.raises(ValueError, match="no frame with every electrode and fiducial"):
        learn_offsets(np.full_like(pred, np.nan), labels, el, fi)


def test_a_2d_networks_fiducial_rays_give_the_offset_they_aim_off_by(rng):
    """A 2D "network" whose fiducial pixels aim at the fiducial moved by one vector in the head's frame, the
    rays a little noisy and one frame's ray wild. From views that span the head widely, the offsets are minus
    that vector within 1 mm (the wild ray left out), and added to the point a new session's rays meet they
    put the fiducials back; from views within some 30 degrees, as a session's are, the part across the views
    is found within 1 mm and the part along them, which the rays hardly pin, is left out, not guessed."""
    from eegexp.localize.fiducials import apply_offsets, learn_ray_offsets

    el_H = _head(rng)
    fid_H = np.array([[0.0, 95.0, -10.0], [-75.0, 0.0, -30.0], [75.0, 0.0, -30.0]])  # NAS, LPA, RPA
    bias_H = np.array([[2.0, -4.0, 12.0], [6.0, 3.0, 15.0], [-6.0, 3.0, 15.0]])  # what the pixels aim off by, in H
    el, fi = list(range(8)), [8, 9, 10]

    def views(poses):
        labels = np.stack([geo.transform_points(T, np.vstack([el_H, fid_H])) for T in poses])
        aimed = np.stack([geo.transform_points(T, fid_H + bias_H) for T in poses])  # in K of each frame
        return aimed + rng.normal(0, 0.5, aimed.shape), labels  # rays through the pixels from the camera's centre

    wide = np.stack([geo.make_T(geo.rotvec_to_matrix(rng.normal(0, 1.0, 3)), [0, 0, 600]) for _ in range(30)])
    rays, labels = views(wide)
    rays[7, 1] += [80.0, 0.0, 0.0]  # a wild LPA pixel
    rays[4, 0] = np.nan  # a frame without a prediction: left out
    off = learn_ray_offsets(rays, labels, el, fi)
    assert off.n_frames == 28  # the wild one out too
    expect = -bias_H @ wide[0][:3, :3].T  # in the frame of the first kept frame's labels (K of frame 0)
    np.testing.assert_allclose(off.offsets, expect, atol=1.0)
    T_M_H = _poses(rng, 1)[0]
    fixed = apply_offsets(geo.transform_points(T_M_H, el_H), geo.transform_points(T_M_H, fid_H + bias_H), off)
    assert np.linalg.norm(fixed - geo.transform_points(T_M_H, fid_H), axis=1).max() < 1.0

    narrow = _poses(rng, 30)
    rays, labels = views(narrow)
    off = learn_ray_offsets(rays, labels, el, fi)
    expect = -bias_H @ narrow[0][:3, :3].T
    for k in range(3):  # each fiducial's mean ray, turned into frame 0's K
        d = rays[:, k] / np.linalg.norm(rays[:, k], axis=1, keepdims=True)
        view = np.mean([narrow[0][:3, :3] @ T[:3, :3].T @ u for T, u in zip(narrow, d)], axis=0)
        view /= np.linalg.norm(view)
        np.testing.assert_allclose(off.offsets[k] - (off.offsets[k] @ view) * view,
                                   expect[k] - (expect[k] @ view) * view, atol=1.0)
        assert abs(off.offsets[k] @ view) <= abs(expect[k] @ view) + 1.0
    with pytest.raises(ValueError, match="2 frame.s. with every fiducial's ray and label"):
        learn_ray_offsets(rays[:2], labels[:2], el, fi)


def test_fiducials_marked_in_several_frames_are_carried_each_by_its_frames_pose_and_their_median_taken(rng, caplog):
    """A fiducial marked in several frames: each mark into M by its frame's registration, the per-axis
    median of them, one slipped mark of three left behind; a mark on a frame whose registration failed is
    left out with a warning while another is left, and is one error naming it where none is."""
    from scipy.spatial.transform import Rotation

    from eegexp.core.data import FIDUCIALS
    from eegexp.core.errors import ArtifactError
    from eegexp.localize.montage import carry_fiducials, marked_on
    from eegexp.localize.register import FramePoses

    truth = dict(zip(FIDUCIALS, ([0.0, 95.0, -20.0], [-75.0, 0.0, -40.0], [75.0, 0.0, -40.0])))
    frames = np.array([2, 5, 9, 11])
    T = np.stack([geo.make_T(Rotation.random(random_state=int(f)).as_matrix(), rng.uniform(-200, 200, 3)) for f in frames])
    ok = np.array([True, True, True, False])
    poses = FramePoses(frames, T, ok, np.array(["", "", "", "fitness"]), np.ones(4), np.ones(4), 0, "test")

    def mark(n, j, off=0.0):
        return int(frames[j]), geo.transform_points(geo.inv(T[j]), np.asarray(truth[n]) + off)

    marks = {"NAS": [mark("NAS", 0), mark("NAS", 1, 0.2), mark("NAS", 2, 30.0)],
             "LPA": [mark("LPA", 1), mark("LPA", 3, 50.0)], "RPA": [mark("RPA", 2)]}
    with caplog.at_level("WARNING", logger="eegexp.localize"):
        got = carry_fiducials(poses, marks, "s")
    assert np.linalg.norm(got["NAS"] - truth["NAS"]) < 0.35  # the median of 0, 0.2 and 30 mm off per axis
    assert np.allclose(got["LPA"], truth["LPA"]) and np.allclose(got["RPA"], truth["RPA"])
    assert "LPA's marks on frame 11, whose registration failed (fitness) are left out; 1 kept" in caplog.text
    assert marked_on(marks) == "marked on frames 2, 5, 9 (NAS), 5, 11 (LPA), 9 (RPA)"
    assert marked_on({n: [mark(n, 0)] for n in FIDUCIALS}) == "marked on frame 2"
    with pytest.raises(ArtifactError, match=r"^s: RPA was marked on frame 11, whose registration failed \(fitness\); "
                       "mark it on another frame$"):
        carry_fiducials(poses, {**marks, "RPA": [mark("RPA", 3)]}, "s")
    with pytest.raises(ArtifactError, match="^s: RPA was marked on frame 4, which is not a frame localized"):
        carry_fiducials(poses, {**marks, "RPA": [(4, np.zeros(3))]}, "s")
