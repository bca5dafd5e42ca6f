"""Carrying a network to another domain (eegexp/learn/adapt.py, the window transfer of eegexp/learn/data.py,
the masked loss and fine-tuning start of eegexp/learn/loop.py)."""

import numpy as np
import pandas as pd
import pytest
import torch

from eegexp.core.camera import KINECT_V2_DEPTH, REALSENSE_D435_DEPTH, PinholeCamera
from eegexp.core.errors import ArtifactError, ConfigError
from eegexp.learn.adapt import draw_frames, manual_targets
from eegexp.learn.augment import hue_rotation, photometric
from eegexp.learn.data import Window, dataset_window, model_window, transfer_window
from eegexp.learn.loop import Feed, Start, _loss, _target_stats

KINECT = PinholeCamera(512, 424, 365.5, 365.5, 254.9, 205.4)  # the preset without its distortion: rays exact


def test_a_window_carried_to_another_camera_sees_the_same_points_in_the_same_network_units(rng):
    box = (150, 100, 220, 200)
    win = transfer_window(box, KINECT, REALSENSE_D435_DEPTH)
    assert win.transferred and win.scale == (426.0 / 365.5, 426.0 / 365.5)
    # points in front of the cameras (same place): their crop coordinates agree to rounding
    pts = np.column_stack([rng.uniform(-120, 120, 40), rng.uniform(-100, 100, 40), rng.uniform(600, 1000, 40)])
    in_kinect = Window(box).to_crop(KINECT.project(pts))
    in_d435 = win.to_crop(REALSENSE_D435_DEPTH.project(pts))
    np.testing.assert_allclose(in_d435, in_kinect, atol=1e-9)
    np.testing.assert_allclose(win.from_crop(in_kinect), REALSENSE_D435_DEPTH.project(pts), atol=1e-9)
    # the crop box covers the same rays: its size scales with the focal length
    u0, v0, w, h = win.box
    assert abs(w - 220 * 426 / 365.5) <= 0.5 and abs(h - 200 * 426 / 365.5) <= 0.5
    # the same camera: the window itself, and a dataset meta or checkpoint says it alike
    assert transfer_window(box, KINECT_V2_DEPTH, KINECT_V2_DEPTH) == Window(box)
    meta = {"crop_box": dict(zip(("u0", "v0", "width", "height"), win.box)),
            "camera_transfer": {"from": KINECT.to_dict(), **win.to_meta()}}
    np.testing.assert_allclose(dataset_window(meta).from_crop(in_kinect), win.from_crop(in_kinect))
    ck = {"crop_box": dict(zip(("u0", "v0", "width", "height"), box)), "depth_camera": KINECT.to_dict()}
    assert model_window(ck, REALSENSE_D435_DEPTH, "x") == win


def test_a_window_that_falls_outside_the_other_camera_is_one_line():
    narrow = PinholeCamera(320, 240, 600.0, 600.0, 160.0, 120.0)
    with pytest.raises(ArtifactError, match="outside this camera's 320x240 image"):
        transfer_window((50, 40, 400, 340), KINECT, narrow, "session x")
    with pytest.raises(ArtifactError, match="smaller than the model's crop"):  # a checkpoint that names no camera
        model_window({"crop_box": {"u0": 0, "v0": 0, "width": 400, "height": 300}}, narrow, "predict.input")


def test_the_frames_drawn_are_nested_seeded_and_bounded():
    pool = np.arange(3, 60, 2)
    k5, k20 = draw_frames(pool, 5, 0, "k"), draw_frames(pool, 20, 0, "k")
    assert len(k5) == 5 and set(k5) <= set(k20) <= set(pool) and list(k20) == sorted(k20)
    assert not np.array_equal(draw_frames(pool, 5, 1, "k"), k5)
    assert np.array_equal(draw_frames(pool, None, 0, "k"), pool)
    with pytest.raises(ConfigError, match="adapt.method.k: 40 frames asked for, but 29 labelled frames are there"):
        draw_frames(pool, 40, 0, "adapt.method.k")


def test_manual_labels_leave_the_electrodes_not_clicked_missing():
    manual = pd.DataFrame({"frame": [4, 4, 9], "electrode": ["Fz", "Cz", "Cz"], "u": [10.0, 20.0, 30.0],
                           "v": [1.0, 2.0, 3.0], "x": [1.0, np.nan, 3.0], "y": [1.0, np.nan, 3.0], "z": [9.0, np.nan, 9.0]})
    frames, uv, xyz, clicked = manual_targets(manual, ["Fz", "Cz", "NAS"])
    assert frames.tolist() == [4, 9] and clicked.tolist() == [[True, True, False], [False, True, False]]
    assert np.isnan(uv[1, 0]).all() and np.isnan(xyz[0, 1]).all() and uv[1, 1].tolist() == [30.0, 3.0]


def test_the_loss_leaves_missing_targets_out_and_their_standardization_falls_back():
    p, y = torch.tensor([[1.0, 2.0, 3.0]]), torch.tensor([[1.0, 0.0, 5.0]])
    m = torch.tensor([[True, False, True]])
    assert float(_loss(p, y, m)) == pytest.approx(2.0)  # (0 + 4) / 2: the missing one left out
    assert float(_loss(p, y, None)) == pytest.approx(8 / 3)
    Y = np.array([[1.0, 10.0, np.nan, np.nan], [3.0, 30.0, np.nan, np.nan]])  # 2 electrodes x (u, v): the 2nd unseen
    mean, std = _target_stats(Y, 2)
    assert mean.tolist() == [2.0, 20.0, 2.0, 20.0] and np.isfinite(std).all()


def test_a_fine_tuning_start_names_what_it_freezes():
    with pytest.raises(ValueError, match="freeze"):
        Start({}, "everything")


def test_photometric_augmentation_changes_colours_only_and_is_drawn_from_its_generator(rng):
    turn = hue_rotation(np.deg2rad(np.array([-30.0, 0.0, 17.0])))
    assert np.allclose(turn @ turn.transpose(0, 2, 1), np.eye(3), atol=1e-12)  # rotations: no colour lost
    assert np.allclose(turn @ np.ones(3), np.ones(3))  # grey stays grey
    rgb = rng.integers(0, 256, (4, 6, 5, 3), dtype=np.uint8)
    a = photometric(rgb, np.random.default_rng(7))
    assert a.dtype == np.uint8 and a.shape == rgb.shape and not np.array_equal(a, rgb)
    assert np.array_equal(a, photometric(rgb, np.random.default_rng(7)))
    assert not np.array_equal(a[0], photometric(rgb[:1], np.random.default_rng(8))[0])
    # the network's inputs: the colour channels differ, the depth channel is the one it was
    depth = rng.integers(500, 900, (4, 6, 5)).astype(np.uint16)
    ds = {"rgb": rgb, "depth": depth}
    feed = Feed("rgbd", [0.5, 0.5, 0.5, 700.0], [0.2, 0.2, 0.2, 100.0], torch.device("cpu"), False, None)
    plain = feed.inputs(ds, np.arange(4))
    augmented = feed.inputs(ds, np.arange(4), "photometric", np.random.default_rng(7))
    assert torch.equal(plain[:, 3], augmented[:, 3]) and not torch.equal(plain[:, :3], augmented[:, :3])
