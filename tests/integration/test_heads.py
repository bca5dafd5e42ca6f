"""Phantoms of other sizes and shapes, a 32-electrode cap, and references that span frames."""

import json

import numpy as np
import open3d as o3d
import pytest

from eegexp.artifacts import capture as cap
from eegexp.capture.sim.phantom import CENTRE_NAMES, _fit_sphere, _fsaverage_scalp, head_phantom, montage_positions
from eegexp.config.composition import compose
from eegexp.core import geometry as geo
from eegexp.core.errors import ConfigError

SMALL = ["rig.sim.scene.head.length_mm=165", "rig.sim.scene.head.breadth_mm=135"]  # 5th percentile of women


def distance_to(v, t, points):
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(t.astype(np.uint32)))
    return scene.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()


def domes(mesh, cap_cfg):
    """Each electrode's base on the scalp: its apex less the dome's height along its normal."""
    return mesh.meta["electrodes_H"] - float(cap_cfg.electrode_height_mm) * mesh.meta["electrode_normals_H"]


@pytest.mark.parametrize("cap_name", ["sim_8ch", "biosemi32"])
def test_a_scaled_phantoms_electrodes_lie_on_its_scaled_scalp(cap_name):
    cfg = compose([*SMALL, f"eeg_cap={cap_name}"])
    mesh = head_phantom(cfg.eeg_cap, cfg.rig.sim.scene)
    scale = np.asarray(mesh.meta["head_scale"])
    assert len(mesh.meta["electrode_names"]) == len(cfg.eeg_cap.electrodes)
    assert np.all(scale < 0.82) and np.all(scale > 0.76), scale
    # the cranium has the configured size (the subdivision's smoothing takes off a fraction of a mm)
    breadth, length, _ = mesh.meta["head_extents_mm"]
    assert abs(breadth - 135) < 1.5 and abs(length - 165) < 1.5, mesh.meta["head_extents_mm"]
    # independently: scaled back about the head's centre, the domes' bases lie on fsaverage's own scalp
    # (Loop subdivision commutes with scaling, so the scaled scalp is exactly fsaverage's, scaled)
    centre, _ = _fit_sphere(montage_positions("fsaverage_1010", CENTRE_NAMES))
    back = centre + (domes(mesh, cfg.eeg_cap) - centre) / scale
    v, t, _ = _fsaverage_scalp(int(cfg.rig.sim.scene.head_subdivisions))
    assert distance_to(v, t, back).max() < 0.05
    # and not on fsaverage's scalp unscaled: the heads differ by centimetres
    assert distance_to(v, t, domes(mesh, cfg.eeg_cap)).min() > 5.0


def test_the_deformation_is_smooth_bounded_and_seeded():
    base = compose(SMALL)
    bumpy = [*SMALL, "rig.sim.scene.head.deformation_mm=4"]
    a = head_phantom(base.eeg_cap, base.rig.sim.scene)
    b = head_phantom(compose(bumpy).eeg_cap, compose(bumpy).rig.sim.scene)
    c = head_phantom(compose(bumpy).eeg_cap, compose(bumpy).rig.sim.scene)
    d = head_phantom(compose([*bumpy, "rig.sim.scene.head.deformation_seed=1"]).eeg_cap,
                     compose([*bumpy, "rig.sim.scene.head.deformation_seed=1"]).rig.sim.scene)
    scalp = a.part < 10  # scalp and cap triangles, not the electrodes
    v, t = a.vertices, a.triangles[scalp]
    off = distance_to(v, t, b.vertices[np.unique(b.triangles[b.part < 10])])
    assert 2.0 < off.max() <= 4.0 + 0.1  # as high as configured (the subdivision rounds the peaks)
    assert np.array_equal(b.vertices, c.vertices)  # one seed, one head
    assert not np.allclose(b.vertices, d.vertices)
    # electrodes sit on the deformed scalp
    assert distance_to(b.vertices, b.triangles[b.part < 10], domes(b, base.eeg_cap)).max() < 0.05


def test_the_default_phantom_is_fsaverage_itself():
    cfg = compose([])
    mesh = head_phantom(cfg.eeg_cap, cfg.rig.sim.scene)
    v, _, _ = _fsaverage_scalp(int(cfg.rig.sim.scene.head_subdivisions))
    assert mesh.meta["head_scale"] == [1.0, 1.0, 1.0]
    assert np.array_equal(mesh.vertices[: len(v)], v)


def test_per_electrode_mode_refuses_a_fixed_reference_frame():
    with pytest.raises(ConfigError, match="labels.reference_frame: 3 names one frame"):
        compose(["labels.reference_mode=per_electrode", "labels.reference_frame=3"])


def test_a_reference_that_spans_frames_carries_each_electrode_with_its_own_frames_pose(study, tmp_path):
    """Each electrode clicked (without noise) in the frame that shows it best; through the calibration,
    eq. (1) with that frame's pose: eq. (2) at that frame gives back exactly the point clicked there,
    and every frame's labels lie near the simulator's truth."""
    from eegexp.artifacts.annotations import read_reference_json
    from eegexp.capture.sim.annotator import reference_clicks_per_electrode
    from eegexp.labels.transfer import clicks_to_reference, transfer_labels
    from eegexp.stages.inputs import transfer_inputs

    root, _ = study
    train = root / "capture" / "train"
    names = list(compose([]).eeg_cap.electrodes)
    ref_frame, frames, clicks = reference_clicks_per_electrode(train, names, noise_px=0.0, seed=0)
    assert len(set(frames)) > 1, frames  # the test is about references that span frames
    assert ref_frame in frames
    truth = cap.read_truth_electrodes(train, ["frame", "electrode", "cos_view", "visible"])
    for name, f in zip(names, frames):  # each in the frame that shows it most face-on
        rows = truth[(truth["electrode"] == name) & truth["visible"].astype(bool)]
        assert rows.loc[rows["frame"] == f, "cos_view"].iloc[0] == pytest.approx(rows["cos_view"].max(), abs=0.05)
    ref = clicks_to_reference(cap.session_frames(train), ref_frame, names, clicks, 3, "test", frames=frames)
    path = tmp_path / "reference.json"
    path.write_text(json.dumps(ref))
    assert [e.get("frame", ref_frame) for e in read_reference_json(path, names)["electrodes"]] == frames

    T_R_K, carried, T_R_EF_ref, _ = transfer_inputs(root / "calibration" / "handeye.json", path, train, names,
                                                    compose([]).rig.limits.workspace.center)
    poses = cap.poses(cap.read_frames(train))
    ids = cap.read_frames(train)["frame"].to_numpy()
    labels = transfer_labels(T_R_EF_ref, T_R_K, carried.points_K, poses)  # (F, N, 3)
    for i, f in enumerate(frames):
        j = int(np.flatnonzero(ids == f)[0])
        np.testing.assert_allclose(labels[j, i], carried.marked_K[i], atol=1e-6)
    # a one-frame transfer of the same points (each taken as if in the reference frame) is far off
    wrong = transfer_labels(T_R_EF_ref, T_R_K, carried.marked_K, poses)
    true_K = truth_positions(train, ids, names)
    err = np.linalg.norm(labels - true_K, axis=2)
    assert np.median(err) < 4.0 and err.max() < 12.0, (np.median(err), err.max())
    moved = [i for i, f in enumerate(frames) if f != ref_frame]
    assert np.median(np.linalg.norm(wrong - true_K, axis=2)[:, moved]) > 3 * np.median(err[:, moved])


def truth_positions(capture_dir, frames, names):
    """The electrodes' true centres in K, (F, N, 3), in the frames' and names' order."""
    t = cap.read_truth_electrodes(capture_dir, ["frame", "electrode", "x", "y", "z"]).set_index(["frame", "electrode"])
    return np.stack([t.loc[[(int(f), n) for n in names], ["x", "y", "z"]].to_numpy(float) for f in frames])


def test_geometry_of_the_carry_against_a_direct_computation(rng):
    """carry_to_reference_frame against eq. (1) per electrode, written out: inv(T_R_EF_i) T_R_K p_i must
    equal inv(T_R_EF_ref) T_R_K p'_i."""
    from eegexp.labels.transfer import carry_to_reference_frame

    def rand_T():
        return geo.make_T(geo.rotvec_to_matrix(rng.normal(size=3) * 0.4), rng.normal(size=3) * 200)

    T_R_K, T_ref = rand_T(), rand_T()
    T_i = np.stack([rand_T() for _ in range(5)])
    p = rng.normal(size=(5, 3)) * 100
    n = rng.normal(size=(5, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    q, m = carry_to_reference_frame(T_R_K, T_ref, T_i, p, n)
    for i in range(5):
        own = np.linalg.inv(T_i[i]) @ T_R_K @ np.r_[p[i], 1.0]
        via_ref = np.linalg.inv(T_ref) @ T_R_K @ np.r_[q[i], 1.0]
        np.testing.assert_allclose(via_ref, own, atol=1e-8)
        np.testing.assert_allclose((np.linalg.inv(T_ref) @ T_R_K)[:3, :3] @ m[i],
                                   (np.linalg.inv(T_i[i]) @ T_R_K)[:3, :3] @ n[i], atol=1e-10)


def test_the_annotation_tool_marks_each_electrode_in_a_frame_of_its_own(study, tmp_path):
    """The tool's reference mode with labels.reference_mode=per_electrode: one electrode list, any frame
    per electrode; a mark elsewhere moves the electrode; the file it writes is the simulated annotator's
    kind (each electrode's frame), and it is reloaded as it was."""
    from eegexp.annotation.session import AnnotationSession
    from eegexp.artifacts.annotations import read_reference
    from eegexp.capture.sim.annotator import reference_clicks_per_electrode

    root, _ = study
    train = root / "capture" / "train"
    names = list(compose([]).eeg_cap.electrodes)
    ref_frame, frames, clicks = reference_clicks_per_electrode(train, names, noise_px=0.0, seed=0)
    out = tmp_path / "reference.json"
    s = AnnotationSession(train, out, "reference", names, 3, spans_frames=True)
    assert s.summary()["spans_frames"]
    other = next(f for f in cap.frame_ids(train) if f != frames[0])
    s.skip(other, names[0])  # "not here": allowed when the reference spans frames
    for name, f, (u, v) in zip(names, frames, clicks):
        assert not out.exists()  # written once every electrode is marked somewhere
        state = s.mark(f, name, float(u), float(v))
    assert state["done"] or state["current"] in ("NAS", "LPA", "RPA")
    ref = read_reference(out, names)
    assert ref["frame"] == ref_frame and ref["frames"].tolist() == frames
    # marking the first electrode again in another frame moves it there
    t = cap.read_truth_electrodes(train, ["frame", "electrode", "u", "v", "visible"])
    row = t[(t["electrode"] == names[0]) & t["visible"].astype(bool) & (t["frame"] != frames[0])].iloc[0]
    s.mark(int(row["frame"]), names[0], float(row["u"]), float(row["v"]))
    assert s.frame_state(frames[0])["elsewhere"][names[0]] == int(row["frame"])
    assert names[0] not in [a["electrode"] for a in s.marks[frames[0]]]
    assert read_reference(out, names)["frames"][0] == int(row["frame"])
    again = AnnotationSession(train, out, "reference", names, 3, spans_frames=True)
    assert {f: again.marks[f] for f in again.frames} == {f: s.marks[f] for f in s.frames}


def test_the_phantom_carries_each_marked_electrode_by_its_frames_registration(study, tmp_path, compose_cfg):
    """With a reference that spans frames, the phantom stage puts each electrode into the model frame
    through the registered pose of the frame it was marked in, not the calibration's eq. (1). With a
    calibration off by 1.5 deg about the workspace centre, the calibration's carry of the clicks is
    millimetres off; the registrations' carry much less (the clouds say how each frame moved)."""
    import shutil

    from eegexp.capture.sim.annotator import reference_clicks_per_electrode
    from eegexp.labels.transfer import clicks_to_reference
    from eegexp.stages.inputs import transfer_inputs
    from eegexp.stages.phantom import phantom

    root, base = study
    work = tmp_path / "tiny"
    shutil.copytree(root / "capture" / "train", work / "capture" / "train")
    he = json.loads((root / "calibration" / "handeye.json").read_text())
    c = np.asarray(compose([]).rig.limits.workspace.center, dtype=float)
    D = geo.make_T(np.eye(3), c) @ geo.make_T(geo.rotvec_to_matrix([0.0, 0.0, np.radians(1.5)]), np.zeros(3)) \
        @ geo.make_T(np.eye(3), -c)
    he["T_R_K"] = (D @ np.asarray(he["T_R_K"])).tolist()
    (work / "calibration").mkdir()
    (work / "calibration" / "handeye.json").write_text(json.dumps(he))
    train = work / "capture" / "train"
    names = list(compose([]).eeg_cap.electrodes)
    ref_frame, frames, clicks = reference_clicks_per_electrode(train, names, noise_px=0.0, seed=0)
    (work / "annotations").mkdir()
    ref_path = work / "annotations" / "reference.json"
    ref_path.write_text(json.dumps(clicks_to_reference(cap.session_frames(train), ref_frame, names, clicks, 3, "test", frames=frames)))
    over = [*base, f"paths.results={tmp_path}", "labels.reference_mode=per_electrode", "labels.refine.method=icp",
            "labels.refine.model=reference"]
    phantom(compose_cfg(*over, f"out_dir={work / 'labels' / 'phantom'}"), progress=False)
    rec = json.loads((work / "labels" / "phantom" / "phantom.json").read_text())
    els = {e["name"]: e for e in rec["electrodes"]}
    assert [els[n]["marked_frame"] for n in names] == frames
    assert {els[n]["carried_by"] for n in names if els[n]["marked_frame"] == ref_frame} == {"reference frame"}
    by_reg = [n for n in names if els[n]["carried_by"] == "registration"]
    assert len(by_reg) >= len([f for f in frames if f != ref_frame]) - 1, {n: els[n]["carried_by"] for n in names}
    # the truth in M: the electrodes' true positions in K at the reference frame, through T_EF_K_ref
    T_EF_K_ref = np.asarray(rec["T_EF_K_ref"])
    true_M = geo.transform_points(T_EF_K_ref, truth_positions(train, [ref_frame], names)[0])
    _, carried, _, _ = transfer_inputs(work / "calibration" / "handeye.json", ref_path, train, names, c)
    by_cal = geo.transform_points(T_EF_K_ref, carried.points_K)  # the calibration's carry
    idx = [names.index(n) for n in by_reg]
    clicked = np.array([[els[n]["click_x"], els[n]["click_y"], els[n]["click_z"]] for n in by_reg])
    err_reg = np.linalg.norm(clicked - true_M[idx], axis=1)
    err_cal = np.linalg.norm(by_cal[idx] - true_M[idx], axis=1)
    # measured: 5.4 against 8.9 mm (medians); on 300-frame sessions with a fused model the 32-electrode
    # cap's refined labels went from 4.0 to 3.0 mm (docs/results.md)
    assert np.median(err_reg) < 0.75 * np.median(err_cal), (err_reg, err_cal)


def test_a_reference_that_spans_frames_in_a_browser(study, tmp_path, browser):
    """In Chromium: each electrode clicked in its own frame (the list says where the others are), one
    moved to another frame by picking it in the list; the file names each electrode's frame."""
    import threading

    from eegexp.annotation.server import serve
    from eegexp.annotation.session import AnnotationSession
    from eegexp.artifacts.annotations import read_reference
    from eegexp.capture.sim.annotator import reference_clicks_per_electrode
    from tests.integration.test_annotate_ui import _click, _wait_current

    root, _ = study
    train = root / "capture" / "train"
    names = list(compose([]).eeg_cap.electrodes)
    _, frames, clicks = reference_clicks_per_electrode(train, names, noise_px=0.0, seed=0)
    out = tmp_path / "reference.json"
    srv = serve(AnnotationSession(train, out, "reference", names, 3, spans_frames=True), 0)
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    try:
        host, port = srv.server_address
        page = browser.new_page(viewport={"width": 1200, "height": 800})
        page.goto(f"http://{host}:{port}/")
        page.wait_for_selector("canvas[data-frame]")

        def show(frame):
            page.locator(f"#frames button[data-frame='{frame}']").click()
            page.wait_for_function(f"document.querySelector('canvas').dataset.frame === '{frame}'")

        for i, (name, f, (u, v)) in enumerate(zip(names, frames, clicks)):
            show(f)
            _wait_current(page, name)  # the electrodes marked in other frames are done here too
            _click(page, float(u), float(v))
            _wait_current(page, names[i + 1] if i + 1 < len(names) else "NAS")
        assert read_reference(out, names)["frames"].tolist() == frames
        # the first electrode, marked again in another frame where it is visible: picked in the list
        t = cap.read_truth_electrodes(train, ["frame", "electrode", "u", "v", "visible"])
        t = t[(t["electrode"] == names[0]) & t["visible"].astype(bool) & (t["frame"] != frames[0])]
        there, u, v = int(t["frame"].iloc[0]), float(t["u"].iloc[0]), float(t["v"].iloc[0])
        show(there)
        item = page.locator("#electrodes li", has_text=names[0]).first
        assert f"(frame {frames[0]})" in item.text_content()
        item.click()
        _wait_current(page, names[0])
        _click(page, u, v)
        _wait_current(page, "NAS")
        assert read_reference(out, names)["frames"][0] == there
        page.close()
    finally:
        srv.shutdown()
        srv.server_close()


def test_fiducials_digitized_in_more_frames_are_fused_by_the_phantom_and_label_every_frame(study, tmp_path, compose_cfg):
    """labels.fiducial_views: the simulated digitizer takes each fiducial again in frames spread over the
    session (the truth in each one's K, or with labels.digitizer_noise_mm that much off); the phantom stage
    carries every reading into the model frame by its frame's registration and records each fiducial's
    median; the refined labels' fiducials are those, carried into each frame by its registered pose."""
    import shutil

    import pandas as pd

    from eegexp.capture.sim.annotator import reference_fiducials
    from eegexp.core.data import FIDUCIALS
    from eegexp.stages.annotate import annotate
    from eegexp.stages.labels import labels
    from eegexp.stages.phantom import phantom

    root, base = study
    work = tmp_path / "tiny"
    for d in ("capture/train", "calibration"):
        shutil.copytree(root / d, work / d)
    train = work / "capture" / "train"
    over = [*base, f"paths.results={tmp_path}", "labels.refine.method=icp", "labels.refine.model=reference",
            "labels.fiducial_views=4"]
    noisy = json.loads(annotate(compose_cfg(*over, "labels.digitizer_noise_mm=1.0", f"out_dir={tmp_path / 'noisy'}"),
                                progress=False).read_text())
    ref = json.loads(annotate(compose_cfg(*over, f"out_dir={work / 'annotations'}"), progress=False).read_text())
    views = ref["fiducial_views"]
    frames = sorted({v["frame"] for v in views})
    assert len(frames) == 3 and ref["frame"] not in frames and frames[-1] - frames[0] >= 8, frames  # spread over 12
    for v in views:
        truth = {f["name"]: f for f in reference_fiducials(train, v["frame"])}[v["name"]]
        assert [v[k] for k in "xyz"] == [truth[k] for k in "xyz"]
    off = [np.linalg.norm([a[k] - b[k] for k in "xyz"]) for a, b in zip(noisy["fiducial_views"], views)]
    assert [(a["name"], a["frame"]) for a in noisy["fiducial_views"]] == [(v["name"], v["frame"]) for v in views]
    assert 0.3 < np.median(off) < 3.5, off  # 1 mm per axis: about 1.5 mm in 3D
    phantom(compose_cfg(*over, f"out_dir={work / 'labels' / 'phantom'}"), progress=False)
    rec = json.loads((work / "labels" / "phantom" / "phantom.json").read_text())
    fid = {f["name"]: f for f in rec["fiducials"]}
    assert set(fid) == set(FIDUCIALS)
    for n in FIDUCIALS:
        assert 2 <= fid[n]["n_views"] <= 4 and ref["frame"] in fid[n]["frames"], fid[n]
    out = labels(compose_cfg(*over, "session=train", f"out_dir={work / 'labels'}"), progress=False)
    df = pd.read_parquet(out).set_index(["frame", "electrode"])
    reg = pd.read_csv(work / "labels" / "train.registration.csv")
    M = np.array([[fid[n][k] for k in "xyz"] for n in FIDUCIALS])
    for T, fr in zip(cap.poses(reg), reg["frame"]):
        got = df.loc[[(int(fr), n) for n in FIDUCIALS], ["x", "y", "z"]].to_numpy(float)
        np.testing.assert_allclose(got, geo.transform_points(geo.inv(T), M), atol=1e-6)
