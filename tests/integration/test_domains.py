"""The simulator's appearance shifts (``rig.sim.domains``; conf/domains/subject.yaml): each one, switched
on alone, changes what the camera films and nothing of the truth, so that a network's error on a shifted
session is the shift's cost and no other."""

import json

import cv2
import numpy as np
import pytest

from eegexp.artifacts.capture import read_camera
from eegexp.capture.sim.render import PART_WALL, light_rgb
from eegexp.capture.sim.rig import make_sim_rig
from eegexp.config.composition import compose
from eegexp.core import geometry as geo
from eegexp.core.camera import CAMERA_PRESETS
from eegexp.core.errors import ConfigError
from eegexp.core.io import read_png
from eegexp.stages.capture import capture, planned_poses
from tests.helpers import small_capture_overrides

SUBJECT = ["domains=subject"]
FRAME = 1


def grab(overrides, base=tuple(SUBJECT)):
    """Frame ``FRAME`` of the test session under ``overrides``: the frame, its truth, the rig."""
    cfg = compose([*base, *overrides])
    plan = planned_poses(cfg, "test")
    rig = make_sim_rig(cfg, "test")
    rig.prepare(FRAME)
    rig.robot.move_to(plan[FRAME])
    return rig.camera.grab(), rig.truth(), rig


@pytest.fixture(scope="module")
def phantom():
    return grab([])


def color_parts(rig) -> np.ndarray:
    """Which part of the scene each colour pixel sees (the renderer's own ray cast, without noise)."""
    w = rig.world
    true = w.true_camera
    return w.caster.cast(true.color, geo.inv(w.T_K_O()) @ true.T_K_C, true.T_K_C).part


def assert_same_truth(a: dict, b: dict, keys=("T_R_EF", "T_K_O", "points_K", "pixels", "visible", "cos_view")):
    for k in keys:
        assert np.array_equal(a[k], b[k]), k


@pytest.mark.parametrize("shift", ["colors", "light", "wall"])
def test_a_shift_of_the_look_changes_the_colour_image_and_nothing_else(phantom, shift):
    (f0, t0, _), (f, t, rig) = phantom, grab([f"capture.sessions.test.domains=[{shift}]"])
    assert np.array_equal(f.depth, f0.depth) and (f.t_color, f.t_depth) == (f0.t_color, f0.t_depth)
    assert_same_truth(t, t0)
    changed = (f.color != f0.color).any(axis=2)
    wall = color_parts(rig) == PART_WALL
    blur = np.ones((7, 7), np.uint8)  # the colour blur (0.7 px) mixes a pixel with its neighbours
    wall_inside = cv2.erode(wall.astype(np.uint8), blur).astype(bool)
    head_inside = cv2.erode((~wall).astype(np.uint8), blur).astype(bool)
    if shift == "colors":  # the cap, the electrodes and the skin: the head's pixels, not the wall's
        assert not changed[wall_inside].any()
        assert changed[head_inside].mean() > 0.9
    elif shift == "wall":  # posters and shelves on the wall: the wall's pixels, not the head's
        assert not changed[head_inside].any()
        assert changed[wall_inside].mean() > 0.99  # a lighter wall, with rectangles of other colours on it
        spread0, spread = (x.color[wall_inside].astype(float).std(0).mean() for x in (f0, f))
        assert spread > 5 * spread0
    else:  # a dimmer warm light: every pixel, redder
        assert changed.mean() > 0.99
        r0, b0 = f0.color[wall_inside][:, [0, 2]].astype(float).mean(0)
        r, b = f.color[wall_inside][:, [0, 2]].astype(float).mean(0)
        assert r / b > 2.0 * (r0 / b0)
        assert f.color[..., 1].mean() < f0.color[..., 1].mean()


def test_another_camera_films_the_same_truth_through_its_own_intrinsics(phantom):
    (f0, t0, _), (f, t, rig) = phantom, grab(["capture.sessions.test.domains=[camera]"])
    d435 = CAMERA_PRESETS["realsense_d435"]()
    assert f.depth.shape == (d435.depth.height, d435.depth.width) == (480, 848)
    assert f.color.shape == (d435.color.height, d435.color.width, 3) == (720, 1280, 3)
    assert_same_truth(t, t0, keys=("T_R_EF", "T_K_O", "points_K"))  # the camera where the Kinect was
    assert np.allclose(t["pixels"], rig.world.true_camera.depth.project(t["points_K"]))
    assert not np.allclose(t["pixels"], t0["pixels"], atol=5.0)
    # the stereo camera's depth is noisier: the scatter of neighbouring pixels on the wall
    assert np.median(np.abs(np.diff(f.depth[f.depth > 2000].astype(float)))) > \
        np.median(np.abs(np.diff(f0.depth[f0.depth > 2000].astype(float))))


def test_a_session_of_every_shift_is_captured_with_its_camera_and_says_what_it_shows(tmp_path):
    out = tmp_path / "test"
    shifts = ["colors", "light", "wall", "camera"]
    capture(compose([*SUBJECT, *small_capture_overrides(out, n=2), f"capture.sessions.test.domains=[{','.join(shifts)}]"]),
            progress=False)
    camera = read_camera(out / "camera.json")
    assert camera.name == "realsense_d435" and (camera.depth.width, camera.color.width) == (848, 1280)
    for i in range(2):  # read as every later stage reads them: checked against camera.json
        assert read_png(out / "frames" / f"{i:06d}_depth.png", False, camera.depth.shape).shape == (480, 848)
        assert read_png(out / "frames" / f"{i:06d}_color.png", True, camera.color.shape).shape == (720, 1280, 3)
    truth = json.loads((out / "truth" / "static.json").read_text())
    assert truth["domains"] == shifts


def test_the_light_of_a_colour_temperature_keeps_its_brightness():
    assert np.allclose(light_rgb(None), 1.0) and np.allclose(light_rgb(6504.0), 1.0, atol=1e-3)
    warm, cool = light_rgb(3000.0), light_rgb(10000.0)
    assert warm[0] > warm[1] > warm[2] and cool[2] > cool[1] > cool[0]
    luma = np.array([0.2126, 0.7152, 0.0722])  # sRGB's Y
    assert luma @ warm == pytest.approx(1.0, abs=0.01) and luma @ cool == pytest.approx(1.0, abs=0.01)
    with pytest.raises(ValueError, match="1000"):
        light_rgb(1000.0)


@pytest.mark.parametrize("overrides, message", [
    (["capture.sessions.test.domains=[fog]"],
     "capture.sessions.test.domains: 'fog' is not a domain of rig.sim.domains (['camera', 'colors', 'light', 'wall'])"),
    (["rig.sim.domains.light.light_temperature_k=900"], "rig.sim.domains.light.light_temperature_k: 900.0 must be >= 1667"),
    (["rig.sim.domains.camera.camera_preset=kinect_v1"],
     "rig.sim.domains.camera.camera_preset: 'kinect_v1' is not one of ['kinect_v2', 'realsense_d435']"),
    (["rig.sim.domains.wall.wall_texture.kind=plaid"],
     "rig.sim.domains.wall.wall_texture.kind: 'plaid' is not one of ['noise', 'clutter']"),
])
def test_a_bad_shift_is_refused_naming_its_key(overrides, message):
    with pytest.raises(ConfigError) as e:
        compose([*SUBJECT, *overrides])
    assert str(e.value) == message


def test_a_session_without_domains_films_the_rig_as_before():
    """No domain defined or named: the session's frame is that of the rig without the domains' config."""
    (f0, _, _), (f, _, _) = grab([]), grab([], base=())
    assert np.array_equal(f.color, f0.color) and np.array_equal(f.depth, f0.depth)
    with pytest.raises(ConfigError, match=r"^capture.sessions.test.domains: 'light' is not a domain of "
                                          r"rig.sim.domains \(none\)"):
        compose(["capture.sessions.test.domains=[light]"])
