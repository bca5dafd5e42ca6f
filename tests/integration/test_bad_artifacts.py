"""Bad data is refused where it is read: each corruption of a copy of the shared study stops the stage
that reads it with one line naming the file, the line or key, and the value, exit status 1, and
nothing written where its output would be."""

import json
import re
import shutil

import numpy as np
import pandas as pd
import pytest

from eegexp.artifacts.layout import Layout
from eegexp.config.composition import compose
from eegexp.stages import run_stage
from eegexp.stages.dataset import dataset
from eegexp.stages.label_quality import label_quality
from eegexp.stages.labels import labels
from eegexp.stages.train import train

PROGRESS = re.compile(r"^\S.*: +\d+%\|.*\| *\d+/\d+ \[")  # a tqdm bar's line


@pytest.fixture
def copy(study, tmp_path):
    """A copy of the shared study, and its overrides pointed at the copy."""
    root, base = study
    shutil.copytree(root, tmp_path / "tiny", ignore=shutil.ignore_patterns("runs", "multirun"))
    return Layout(tmp_path / "tiny"), [b for b in base if not b.startswith("paths.results")] + [
        f"paths.results={tmp_path}"]


def refused(capsys, name, fn, cfg, out):
    """Run a stage as its app does; return its one-line error after checking the exit and the disk."""
    if out.exists():
        out.unlink()
    with pytest.raises(SystemExit) as e:
        run_stage(name, fn, cfg)
    assert e.value.code == 1
    # a fault found mid-way leaves the stage's progress bar above its line
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip() and not PROGRESS.match(ln)]
    assert len(lines) == 1 and lines[0].startswith(f"eegexp {name}: error: "), lines
    assert not out.exists(), f"{out} was written"
    return lines[0].removeprefix(f"eegexp {name}: error: ")


def edit_csv(path, fn):
    df = pd.read_csv(path)
    fn(df)
    df.to_csv(path, index=False)


def edit_json(path, fn):
    d = json.loads(path.read_text())
    fn(d)
    path.write_text(json.dumps(d))


def labels_run(copy, capsys, session="train"):
    L, base = copy
    cfg = compose(base + [f"session={session}", f"out_dir={L.label_dir.path}"])
    return refused(capsys, "labels", labels, cfg, L.labels(session))


def test_a_nan_pose_in_frames_csv(copy, capsys):
    L, _ = copy
    edit_csv(L.capture("train").frames_csv, lambda df: df.__setitem__("x", df["x"].where(df["frame"] != 3)))
    msg = labels_run(copy, capsys)
    assert msg == (f"{L.capture('train').frames_csv}: line 5 (frame 3): column 'x' = nan is empty or NaN, a value is "
                   "required")


def test_a_duplicated_frame_number(copy, capsys):
    L, _ = copy
    edit_csv(L.capture("train").frames_csv, lambda df: df.__setitem__("frame", df["frame"].replace(4, 3)))
    assert labels_run(copy, capsys) == f"{L.capture('train').frames_csv}: line 5 (frame 3): frame 3 appears more than once"


def test_a_frame_without_its_images(copy, capsys):
    L, _ = copy
    L.capture("train").depth_png(7).unlink()
    assert labels_run(copy, capsys) == (f"{L.capture('train').frames_csv}: frame 7 has no image 000007_depth.png in "
                                        f"{L.capture('train').frames_dir}")


def test_camera_json_without_the_depth_distortion(copy, capsys):
    L, _ = copy
    edit_json(L.capture("train").camera_json, lambda d: d["depth"].pop("dist"))
    assert labels_run(copy, capsys) == f"{L.capture('train').camera_json}: key depth.dist is missing"


def test_a_reference_missing_an_electrode_or_with_a_null_coordinate(copy, capsys):
    L, _ = copy
    ref = L.reference.read_text()
    edit_json(L.reference, lambda d: d["electrodes"].pop())
    assert labels_run(copy, capsys) == f"{L.reference}: electrode(s) ['Pz'] of eeg_cap.electrodes are not annotated"
    L.reference.write_text(ref)
    edit_json(L.reference, lambda d: d["electrodes"][2].__setitem__("x", None))
    assert labels_run(copy, capsys) == f"{L.reference}: key electrodes[2].x = None: Input should be a valid number"


def test_a_handeye_translation_in_the_wrong_unit(copy, capsys):
    L, _ = copy

    def to_micrometres(d):
        T = np.array(d["T_R_K"])
        T[:3, 3] *= 1000
        d["T_R_K"] = T.tolist()

    edit_json(L.handeye, to_micrometres)
    msg = labels_run(copy, capsys)
    assert msg.startswith(f"{L.handeye}: T_R_K puts the camera ") and msg.endswith(
        "mm from the robot base; it must lie within 100-10000 mm (a translation in metres or micrometres is outside)")


def test_a_non_numeric_entry_in_handeye_json(copy, capsys):
    L, _ = copy
    edit_json(L.handeye, lambda d: d["T_R_K"][0].__setitem__(3, "about a metre"))
    assert labels_run(copy, capsys) == f"{L.handeye}: key T_R_K[0][3] = 'about a metre': Input should be a valid number"


def test_a_non_numeric_v_in_manual_csv(copy, capsys):
    L, base = copy
    edit_csv(L.manual, lambda df: df.__setitem__("v", df["v"].astype(object).where(df.index != 2, "12,5")))
    frame = int(pd.read_csv(L.manual)["frame"].iloc[2])
    cfg = compose(base + [f"out_dir={L.label_dir.path}"])
    msg = refused(capsys, "label_quality", label_quality, cfg, L.label_quality)
    assert msg == f"{L.manual}: line 4 (frame {frame}): column 'v' = '12,5' is not a finite number"


def test_a_truncated_labels_parquet(copy, capsys):
    L, base = copy
    p = L.labels("test")
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    cfg = compose(base + ["session=test", f"out_dir={L.dataset('test').path}"])
    msg = refused(capsys, "dataset", dataset, cfg, L.dataset("test").meta)
    assert msg.startswith(f"{p}: not a readable parquet file (")


def test_dataset_meta_that_does_not_match_its_arrays_or_is_not_json(copy, capsys):
    L, base = copy
    meta = L.dataset("train").meta
    text = meta.read_text()
    edit_json(meta, lambda d: d["frames"].extend([100, 101]))
    run = L.run("densenet121-rgbd-2d")
    cfg = compose(base + ["model=densenet121", "modality=rgbd", "target=2d", f"out_dir={run.path}",
                          f"train.dataset_dir={L.dataset('train').path}", "train.epochs=1"])
    msg = refused(capsys, "train", train, cfg, run.model)
    h, w = json.loads(text)["input_size"]
    assert msg == (f"{L.dataset('train').array('rgb')}: shape (12, {h}, {w}, 3), but {meta} says (14, {h}, {w}, 3) "
                   f"(14 frames, 11 electrodes, input {h}x{w})")  # the 8 and the fiducials
    meta.write_text(text[:-10])
    msg = refused(capsys, "train", train, cfg, run.model)
    assert msg.startswith(f"{meta}: not valid JSON (")


def _png(path, img):
    import cv2

    ok, buf = cv2.imencode(".png", img)
    assert ok
    path.write_bytes(buf.tobytes())


def _half(path):
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    _png(path, img[::2, ::2].copy())
    return f"{img.shape[1] // 2} x {img.shape[0] // 2} px, but its camera in camera.json is {img.shape[1]} x {img.shape[0]} px"


def _camera(key, value):
    return lambda L: edit_json(L.capture("train").camera_json, lambda d: d["depth"].__setitem__(key, value))


# each corruption of the train session, and the end of the one line the labels stage (depth) or the
# dataset stage (colour) stops with; {camera} and {png} are the files named
IMAGE_FAULTS = {
    "negative depth focal length": (_camera("fx", -365.5), "labels", "{camera}: key depth.fx = -365.5: must be positive"),
    "principal point outside": (_camera("cy", 5000.0), "labels",
                                "{camera}: key depth.cy = 5000.0: the principal point must lie inside the image (0 to {h} px)"),
    "NaN distortion": (lambda L: edit_json(L.capture("train").camera_json,
                                           lambda d: d["color"]["dist"].__setitem__(0, float("nan"))),
                       "labels", "{camera}: key color.dist[0] = nan: not a finite number"),
    "a depth PNG of half the size": (lambda L: _half(L.capture("train").depth_png(3)), "labels", "{png}: {half}"),
    "a truncated depth PNG": (lambda L: L.capture("train").depth_png(3).write_bytes(
        L.capture("train").depth_png(3).read_bytes()[:2000]), "labels", "{png}: not a readable image (truncated or not a PNG)"),
    "an 8-bit depth PNG": (lambda L: _png(L.capture("train").depth_png(3), np.zeros((424, 512), np.uint8)), "labels",
                           "{png}: a depth image must be 16-bit (mm) with 1 channel, got 8-bit with 1 channel"),
    "a colour PNG as depth": (lambda L: shutil.copy(L.capture("train").color_png(3), L.capture("train").depth_png(3)),
                              "labels", "{png}: a depth image must be 16-bit (mm) with 1 channel, got 8-bit with 3 channels"),
    "a grey colour PNG": (lambda L: _png(L.capture("train").color_png(3), np.zeros((10, 10), np.uint8)), "dataset",
                          "{png}: a colour image must be 8-bit with 3 channels, got 8-bit with 1 channel"),
    "a 16-bit colour PNG": (lambda L: _png(L.capture("train").color_png(3), np.zeros((10, 10, 3), np.uint16)), "dataset",
                            "{png}: a colour image must be 8-bit with 3 channels, got 16-bit with 3 channels"),
    "a colour PNG of half the size": (lambda L: _half(L.capture("train").color_png(3)), "dataset", "{png}: {half}"),
}


@pytest.mark.parametrize("fault", list(IMAGE_FAULTS))
def test_an_image_or_camera_that_does_not_fit_is_one_line(copy, capsys, fault):
    """Every image is checked against its camera where it is read (size, bit depth, channels, readable),
    and camera.json's intrinsics are plausible (positive focal lengths, the principal point inside the
    image, finite distortion)."""
    L, base = copy
    corrupt, stage, expect = IMAGE_FAULTS[fault]
    h = json.loads(L.capture("train").camera_json.read_text())["depth"]["height"]
    half = corrupt(L)
    png = L.capture("train").depth_png(3) if stage == "labels" else L.capture("train").color_png(3)
    expect = expect.format(camera=L.capture("train").camera_json, png=png, half=half, h=h)
    if stage == "labels":
        assert labels_run(copy, capsys) == expect
    else:
        cfg = compose(base + ["session=train", f"out_dir={L.dataset('train').path}"])
        assert refused(capsys, "dataset", dataset, cfg, L.dataset("train").meta) == expect


@pytest.fixture
def small_disk(tmp_path):
    """A tmpfs mounted for the test (root only; skipped where none can be), unmounted afterwards."""
    import subprocess

    mnt = tmp_path / "disk"
    mnt.mkdir()

    def mount(size_kb: int, remount: bool = False) -> None:
        opts = f"remount,size={size_kb}k" if remount else f"size={size_kb}k"
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", opts, "tmpfs", str(mnt)], capture_output=True, text=True)
        if r.returncode:
            pytest.skip(f"no tmpfs can be mounted here: {r.stderr.strip()}")

    yield mnt, mount
    subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def test_a_full_disk_is_one_line_keeps_nothing_torn_and_the_rerun_finishes(copy, capsys, small_disk):
    """The dataset stage writing onto a disk with room for half of its arrays: one line naming the folder,
    the file, the megabytes it needed and those free, exit 1; no temporary file left, no meta.json (what
    Snakemake's rerun looks for); then, space freed, the same command finishes with the study's own bytes."""
    L, base = copy
    mnt, mount = small_disk
    made = L.dataset("train").path
    total = sum(f.stat().st_size for f in made.glob("*.npy"))
    mount(max(64, total // 2 // 1024))
    out = mnt / "dataset"
    cfg = compose(base + ["session=train", f"out_dir={out}"])
    msg = refused(capsys, "dataset", dataset, cfg, out / "meta.json")
    assert re.fullmatch(rf"{re.escape(str(out))}: no space left on the device for \S+\.npy \(\d+\.\d MB needed, "
                        r"\d+\.\d MB free\); free some space and run the same command again \(what is written is kept\)",
                        msg), msg
    assert not [p.name for p in out.iterdir() if p.name.endswith(".tmp")]
    mount(4 * total // 1024 + 1024, remount=True)  # space freed
    run_stage("dataset", dataset, cfg)
    assert sorted(p.name for p in out.glob("*.npy")) == sorted(p.name for p in made.glob("*.npy"))
    for f in made.glob("*.npy"):
        assert (out / f.name).read_bytes() == f.read_bytes(), f.name
    assert (out / "meta.json").exists()
