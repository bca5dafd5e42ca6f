"""Labels beyond the calibration: each frame registered to a model of the phantom, the
electrodes from many views, projected pixels; on the shared study's frames, against the simulator's
truth where it has one."""

import hashlib
import json
import shutil

import cv2
import numpy as np
import pandas as pd
import pytest

from eegexp.artifacts import annotations, calibration
from eegexp.artifacts import capture as cap
from eegexp.core import geometry as geo
from tests.helpers import NAMES

# labels/{session}.parquet of the shared study as the paper's method writes them (labels.fiducials false),
# from before the labels beyond the calibration existed: the paper's labels must stay these bytes. Floating point
# follows the CPU's vector units (numpy, OpenCV and Open3D pick their kernels by it), so each CPU
# family writes its own bytes: an Intel Xeon (Sapphire Rapids) the first, an AMD EPYC the second
PAPER_LABELS_SHA256 = {
    "test": ("9a953983dffc169684dfcff6ede36bd03503205d89d909778bbd6e3993d52dfb",
             "6d3d9b1d5e01d1ff7ad45fa5a637592ddd25f55f4e3aa61347e8d90bdbf0f24f"),
    "train": ("7fdba66838f792050ecf890d758c66ab6f40fcaf11ed23d2ac4d9fbc907ff049",
              "aa39e028144f237b21257d3a61c85fa458f3eaeda59efa790ea6db81eab7453a"),
}
REFINED = ["labels.refine.method=colored", "labels.refine.model=fused", "labels.electrodes=views",
           "labels.pixel=project", "labels.fused.frames=12", "labels.fused.rounds=2", "labels.views.min_views=2",
           "labels.views.min_cos=0.6", "labels.workers=1"]


def test_the_paper_method_still_writes_the_same_labels_byte_for_byte(study, tmp_path):
    """The paper's labels (no fiducials) are the bytes they were; the study's, with the fiducials, hold the same
    electrode rows."""
    from eegexp.config.composition import compose
    from eegexp.stages.labels import labels

    root, base = study
    for session, sha in PAPER_LABELS_SHA256.items():
        out = labels(compose(base + [f"session={session}", "labels.fiducials=false", f"out_dir={tmp_path}"]),
                     progress=False)
        assert hashlib.sha256(out.read_bytes()).hexdigest() in sha, session
        with_fid = pd.read_parquet(root / "labels" / f"{session}.parquet")
        pd.testing.assert_frame_equal(with_fid[with_fid["electrode"].isin(NAMES)].reset_index(drop=True),
                                      pd.read_parquet(out))
    reg = pd.read_csv(root / "labels" / "test.registration.csv")
    assert (reg["method"] == "none").all() and (reg["reason"] == "off").all()


@pytest.fixture(scope="module")
def setup(study):
    """The shared study's phantom model as experiment=refined builds it (a TSDF of its 12 training frames
    at their poses registered to the reference frame's cloud), its electrodes in M, and eq. (2)'s poses of
    the test frames."""
    from eegexp.labels.registration import bounding_sphere, fuse_model, model_from_frame, register_session
    from eegexp.labels.settings import FuseSettings, RefineSettings

    root, _ = study
    T_R_K, _ = calibration.read_handeye(root / "calibration" / "handeye.json")
    ref = annotations.read_reference(root / "annotations" / "reference.json", NAMES)
    train = root / "capture" / "train"
    frames = cap.read_frames(train)
    T_M_K_ref = geo.inv(cap.pose_of(frames, ref["frame"], "ref")) @ T_R_K
    camera = cap.read_camera(train)
    s = RefineSettings(method="colored")
    el_M = geo.transform_points(T_M_K_ref, ref["points_K"])
    center, radius = bounding_sphere(ref["points_K"], s.crop_margin_mm)
    first = model_from_frame(cap.read_depth(train, ref["frame"]), cap.read_color(train, ref["frame"]), camera,
                             T_M_K_ref, center, radius, 2.0)
    fr = frames["frame"].to_numpy()
    regs = register_session(cap.session_frames(train), fr, geo.inv(cap.poses(frames)) @ T_R_K, el_M, first, s, 1, False)
    T = np.array([g.T_EF_K for g in regs])
    centers = geo.transform_points(geo.inv(T), np.broadcast_to(el_M, (len(T),) + el_M.shape)).mean(1)
    model = fuse_model(lambda j: (cap.read_depth(train, int(fr[j])), cap.read_color(train, int(fr[j]))), T, centers,
                       radius, camera, FuseSettings())
    test = root / "capture" / "test"
    T_init = geo.inv(cap.poses(cap.read_frames(test))) @ T_R_K
    return {"model": model, "el_M": el_M, "camera": camera, "s": s, "radius": radius, "test": test, "T_init": T_init,
            "train": train}


def _cloud(setup, frame, T_init, depth=None):
    from eegexp.labels.registration import crop_cloud

    center = geo.transform_points(geo.inv(T_init), setup["el_M"]).mean(0)
    depth = cap.read_depth(setup["test"], frame) if depth is None else depth
    return crop_cloud(depth, setup["camera"], center, setup["radius"], cap.read_color(setup["test"], frame))


def test_a_frame_perturbed_by_3_mm_and_1_deg_is_registered_back(setup):
    """The same frame from eq. (2)'s pose and from that pose moved 3 mm and turned 1 deg: both land on
    one pose, within 0.5 mm (at every electrode) and 0.1 deg."""
    from eegexp.labels.registration import correction_size, register_cloud

    pc = setup["model"].o3d()
    T0 = setup["T_init"][1]
    # the robot's reported flange pose off by 3 mm and 1 deg (in the flange frame): T_R_EF' = T_R_EF dT, so
    # eq. (2) gives T_M_K' = inv(T_R_EF') T_R_K = inv(dT) T_M_K
    dT = geo.make_T(geo.rotvec_to_matrix(np.radians(1.0) * np.array([0.6, -0.8, 0.0])), [0.0, 3.0, 0.0])
    T0p = geo.inv(dT) @ T0
    moved, turned = correction_size(T0, T0p, setup["el_M"])
    assert moved > 3.0 and turned == pytest.approx(1.0)
    pts, rgb = _cloud(setup, 1, T0)
    a = register_cloud(pc, pts, rgb, T0, setup["el_M"], setup["s"], 1)
    b = register_cloud(pc, pts, rgb, T0p, setup["el_M"], setup["s"], 1)
    assert a.accepted and b.accepted, (a, b)
    assert b.correction_mm > 2.5  # it did move back
    mm, deg = correction_size(a.T_EF_K, b.T_EF_K, setup["el_M"])
    assert mm < 0.5 and deg < 0.1, (mm, deg)


def test_frames_without_depth_or_half_out_of_view_are_flagged_and_keep_eq2(setup):
    from eegexp.labels.registration import register_cloud

    pc = setup["model"].o3d()
    T0 = setup["T_init"][2]
    none = register_cloud(pc, *_cloud(setup, 2, T0, np.zeros(setup["camera"].depth.shape, np.uint16)), T0,
                          setup["el_M"], setup["s"], 2)
    assert none.reason == "no_depth" and np.array_equal(none.T_EF_K, T0)
    # the image's edge through the middle of the phantom: no depth left of its projected centre
    depth = cap.read_depth(setup["test"], 2).copy()
    u = int(setup["camera"].depth.project(geo.transform_points(geo.inv(T0), setup["el_M"]).mean(0))[0])
    depth[:, :u] = 0
    half = register_cloud(pc, *_cloud(setup, 2, T0, depth), T0, setup["el_M"], setup["s"], 2)
    assert half.reason in ("coverage", "fitness") and not half.accepted and np.array_equal(half.T_EF_K, T0), half
    whole = register_cloud(pc, *_cloud(setup, 2, T0), T0, setup["el_M"], setup["s"], 2)
    assert whole.accepted and whole.coverage > 0.6 and half.coverage < 0.6


def test_the_fused_model_lies_on_the_true_scalp(setup, study, compose_cfg):
    """The TSDF of the study's 12 training frames, rigidly aligned to the simulator's phantom (the model
    frame is EF only as the calibration sees it): its points lie within 1 mm of the true surface on average."""
    import open3d as o3d

    from eegexp.capture.sim.phantom import head_phantom

    _, base = study
    model = setup["model"]
    assert len(model.points) > 3000
    cfg = compose_cfg(*base)
    mesh = head_phantom(cfg.eeg_cap, cfg.rig.sim.scene)
    T_EF_H = np.asarray(cap.read_truth_static(setup["train"])["T_EF_H"])
    tm = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(mesh.vertices), o3d.utility.Vector3iVector(mesh.triangles))
    tm.compute_vertex_normals()
    target = o3d.geometry.PointCloud(tm.vertices)
    target.normals = tm.vertex_normals
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(model.points))
    reg = o3d.pipelines.registration
    fit = reg.registration_icp(src, target, 10.0, geo.inv(T_EF_H), reg.TransformationEstimationPointToPlane(),
                               reg.ICPConvergenceCriteria(max_iteration=60))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(tm))
    p = geo.transform_points(np.asarray(fit.transformation), model.points).astype(np.float32)
    d = scene.compute_distance(o3d.core.Tensor(p)).numpy()
    assert np.mean(d) < 1.0, np.mean(d)
    # and the alignment was a small correction of the calibration's view, not another fit
    assert np.linalg.norm(np.asarray(fit.transformation)[:3, 3] - geo.inv(T_EF_H)[:3, 3]) < 20.0


def test_refined_labels_through_the_stages(study, tmp_path, compose_cfg):
    """The phantom, labels and label_quality stages with experiment=refined's methods on the shared
    study (a copy whose test frame 0 has lost its depth): every method side by side in quality.csv, the
    blind frame flagged and labelled by eq. (2), the others refined and closer to the truth."""
    from eegexp.stages.label_quality import label_quality
    from eegexp.stages.labels import labels
    from eegexp.stages.phantom import phantom

    root, base = study
    work = tmp_path / "tiny"
    for d in ("calibration", "annotations"):
        shutil.copytree(root / d, work / d)
    shutil.copytree(root / "capture" / "train", work / "capture" / "train")
    shutil.copytree(root / "capture" / "test", work / "capture" / "test")
    blind = work / "capture" / "test" / "frames" / "000000_depth.png"
    cv2.imwrite(str(blind), np.zeros(cv2.imread(str(blind), cv2.IMREAD_UNCHANGED).shape, np.uint16))
    over = [*base, f"paths.results={tmp_path}", *REFINED]
    phantom(compose_cfg(*over, f"out_dir={work / 'labels' / 'phantom'}"), progress=False)
    rec = json.loads((work / "labels" / "phantom" / "phantom.json").read_text())
    assert rec["source"] == "views" and rec["model"] == "fused" and sum(e["n_views"] > 0 for e in rec["electrodes"]) >= 4
    # the views of each electrode chosen by the fused surface's normal under its click: a unit vector on
    # the click's side, and how face-on they had to be (labels.views.min_cos, 0.6 here: no fallback set)
    for e in rec["electrodes"]:
        nv = np.array(e["view_normal"])
        assert abs(np.linalg.norm(nv) - 1) < 1e-9 and nv @ np.array(e["normal"]) > 0 and e["view_min_cos"] == 0.6, e
    for session in ("test",):
        labels(compose_cfg(*over, f"session={session}", f"out_dir={work / 'labels'}"), progress=False)
    label_quality(compose_cfg(*over, f"out_dir={work / 'labels'}"), progress=False)
    reg = pd.read_csv(work / "labels" / "test.registration.csv")
    assert reg.set_index("frame").loc[0, "reason"] == "no_depth"
    assert reg["accepted"].sum() >= len(reg) - 1
    q = pd.read_csv(work / "labels" / "quality.csv")
    assert {"paper", "refined", "refined+views", "refined+views+projected"} <= set(q["method"])
    assert q.loc[q["used"], "method"].unique().tolist() == ["refined+views+projected"]
    assert (work / "labels" / "quality_vs_rotation.png").stat().st_size > 10_000
    mae = q[(q["reference"] == "truth") & (q["target"] == "3d")].set_index("method")["mae"]
    assert mae["refined+views+projected"] < mae["paper"], mae
    # the blind frame's labels are eq. (2)'s through the views' electrodes: the paper's pose, unchanged
    new = pd.read_parquet(work / "labels" / "test.parquet").set_index(["frame", "electrode"])
    T_R_K, _ = calibration.read_handeye(work / "calibration" / "handeye.json")
    T0 = geo.inv(cap.poses(cap.read_frames(work / "capture" / "test"))[0]) @ T_R_K
    el = np.array([[e["x"], e["y"], e["z"]] for e in rec["electrodes"]])
    np.testing.assert_allclose(new.loc[0].loc[NAMES][["x", "y", "z"]].to_numpy(),
                               geo.transform_points(geo.inv(T0), el), atol=1e-9)


def test_the_camera_pose_is_solved_again_from_registered_poses():
    """Y A_j = B_j X on exact synthetic poses: the camera pose and the model's offset on the flange, recovered."""
    from eegexp.labels.registration import solve_T_R_K, transform_difference

    rng = np.random.default_rng(3)
    Y = geo.make_T(geo.rotvec_to_matrix(rng.normal(size=3)), rng.normal(size=3) * 500)
    X = geo.make_T(geo.rotvec_to_matrix(0.3 * rng.normal(size=3)), rng.normal(size=3) * 100)
    B = np.array([geo.make_T(geo.rotvec_to_matrix(0.3 * rng.normal(size=3)), rng.normal(size=3) * 200)
                  for _ in range(30)])
    A = geo.inv(Y)[None] @ B @ X[None]
    Ys, Xs = solve_T_R_K(B, geo.inv(A))
    mm, deg = transform_difference(Y, Ys, np.array([250.0, 0.0, 150.0]))
    assert mm < 1e-3 and deg < 1e-4
    np.testing.assert_allclose(Xs, X, atol=1e-3)
