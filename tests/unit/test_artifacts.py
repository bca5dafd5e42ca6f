"""The artifact contract (eegexp/artifacts/): the layout's paths, the readers' checks, and the
document docs/artifacts.md that is written from the specs."""

import json

import numpy as np
import pandas as pd
import pytest

from eegexp.artifacts import annotations, calibration, capture, dataset, docs, labels, runs
from eegexp.artifacts.layout import DATASET_ARRAYS, SESSIONS, Layout, run_name
from eegexp.core.errors import ArtifactError


def test_docs_artifacts_md_is_written_from_the_code():
    head, generated = docs.split(docs.DOC.read_text())
    assert generated == docs.render(), "docs/artifacts.md is stale: run python -m eegexp.artifacts.docs"
    assert "## Frames, units, conventions" in head
    for family in (capture, calibration, annotations, labels, dataset, runs):
        for spec in family.SPECS:
            assert f"### `{spec.path}`" in generated


def test_layout_is_the_documented_tree(tmp_path):
    L = Layout(tmp_path / "tiny")
    assert L.capture("train").color_png(7) == tmp_path / "tiny/capture/train/frames/000007_color.png"
    assert L.capture("test").frames_csv.relative_to(L.root).as_posix() == "capture/test/frames.csv"
    assert L.handeye.relative_to(L.root).as_posix() == "calibration/handeye.json"
    assert L.labels("test").relative_to(L.root).as_posix() == "labels/test.parquet"
    assert L.run(run_name("densenet121", "rgbd", "3d")).model.relative_to(L.root).as_posix() == \
        "runs/densenet121-rgbd-3d/model.pt"
    assert L.report.figure("qualitative.png").relative_to(L.root).as_posix() == "report/figures/qualitative.png"
    assert L.log("train", "a-b-c").name == "train.a-b-c.log" and L.benchmark("report").name == "report.tsv"
    with pytest.raises(KeyError, match="no report file"):
        L.report.file("table2.md")
    outs = L.study_outputs([run_name("densenet121", "rgb", "2d")])
    # a capture: frames.csv, camera.json, rig.json, the images, the truth; labels: two sessions' labels and
    # registrations, the quality table and its figure; a dataset: its meta and arrays; a run: model,
    # history, train.json, metrics, predictions
    assert len(outs) == len(set(outs)) == 5 * len(SESSIONS) + 3 + 2 + 6 + 2 * (1 + len(DATASET_ARRAYS)) + 5 + 7 + 3
    # the labels beyond the paper: the phantom's model and its electrodes besides
    assert set(L.study_outputs([run_name("densenet121", "rgb", "2d")], phantom=True)) - set(outs) == {
        L.root / "labels/phantom/model.ply", L.root / "labels/phantom/phantom.json"}


def test_one_column_list_for_manual_labels_and_predictions():
    assert annotations.POINT_COLUMNS == ["frame", "electrode", "u", "v", "x", "y", "z"]
    assert annotations.MANUAL.column_names == annotations.POINT_COLUMNS
    assert runs.PREDICTIONS.column_names == annotations.POINT_COLUMNS


def test_frames_round_trip_and_a_missing_column_names_the_file(tmp_path):
    T = np.stack([np.eye(4)] * 3)
    T[:, :3, 3] = [[1, 2, 3], [4, 5, 6], [7, 8, 9]]
    frames = pd.DataFrame({"frame": [0, 1, 2], "t_color": 0.1, "t_depth": 0.2, "t_pose": 0.0, **capture.pose_table(T)})
    capture.write_frames(tmp_path, frames)
    back = capture.read_frames(tmp_path, images=False)
    assert list(back.columns) == capture.FRAME_COLUMNS
    np.testing.assert_allclose(capture.poses(back), T)
    np.testing.assert_allclose(capture.pose_of(back, 1, "here"), T[1])
    back.drop(columns=["rz"]).to_csv(tmp_path / "frames.csv", index=False)
    with pytest.raises(ArtifactError, match=r"frames.csv: missing column\(s\) \['rz'\]"):
        capture.read_frames(tmp_path, images=False)


def test_model_file_keys_are_checked_on_both_sides(tmp_path):
    with pytest.raises(ArtifactError, match="the model file lacks"):
        runs.write_model(tmp_path / "model.pt", {"state_dict": {}})
    runs.save_torch(tmp_path / "other.pt", {"weights": 1})
    with pytest.raises(ArtifactError, match=r"other.pt: not a model file of this project"):
        runs.read_model(tmp_path / "other.pt")


def test_a_checkpoint_keeps_its_resumable_state_until_the_last_epoch(tmp_path):
    """last.pt: an unfinished run's must hold what a run resumes from; a finished one's is written
    without it (the weights and Adam's state, three times the network); old and foreign files."""
    import torch

    head = {"fingerprint": "f", "epoch": 2, "history": [{"epoch": 1}, {"epoch": 2}], "best_val": 0.5, "best_epoch": 1}
    state = {"model": {"w": torch.ones(1000)}, "optimizer": {"state": {}}, "scheduler": {"last_epoch": 2},
             "torch_rng": torch.get_rng_state(), "numpy_rng": "{}"}
    with pytest.raises(ArtifactError, match=r"last.pt: an unfinished run's checkpoint lacks \['optimizer'\]"):
        runs.write_checkpoint(tmp_path / "last.pt",
                              {**head, "finished": False, **{k: v for k, v in state.items() if k != "optimizer"}})
    with pytest.raises(ArtifactError, match=r"last.pt: the checkpoint lacks \['finished'\]"):
        runs.write_checkpoint(tmp_path / "last.pt", {**head, **state})
    runs.write_checkpoint(tmp_path / "going.pt", {**head, **state, "finished": False})
    going = runs.read_checkpoint(tmp_path / "going.pt")
    assert going.keys() == {*head, *state, "finished"} and torch.equal(going["model"]["w"], torch.ones(1000))
    runs.write_checkpoint(tmp_path / "done.pt", {**head, **state, "finished": True})
    done = runs.read_checkpoint(tmp_path / "done.pt")
    assert done == {**head, "finished": True}
    assert (tmp_path / "done.pt").stat().st_size < (tmp_path / "going.pt").stat().st_size - 4000
    # before the finished key: a checkpoint without an optimizer's state was a finished run's
    runs.save_torch(tmp_path / "old.pt", {**head, "model": state["model"], "scheduler": {}})
    assert runs.read_checkpoint(tmp_path / "old.pt")["finished"] is True
    runs.save_torch(tmp_path / "torn.pt", {**head, "optimizer": {}})
    with pytest.raises(ArtifactError, match=r"torn.pt: not a checkpoint of this project \(no \['model', 'scheduler', "
                                            r"'torch_rng', 'numpy_rng'\]\); delete it to start over"):
        runs.read_checkpoint(tmp_path / "torn.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a torch file")
    with pytest.raises(ArtifactError, match=r"junk.pt: unreadable checkpoint .*delete it to start over") as e:
        runs.read_checkpoint(tmp_path / "junk.pt")
    assert "\n" not in str(e.value)  # torch's page-long reason, cut to one line
    runs.save_torch(tmp_path / "list.pt", [1, 2])
    with pytest.raises(ArtifactError, match=r"list.pt: not a checkpoint of this project"):
        runs.read_checkpoint(tmp_path / "list.pt")


def test_handeye_must_hold_rigid_transforms(tmp_path):
    path = tmp_path / "handeye.json"
    path.write_text(json.dumps({"T_R_K": (2 * np.eye(4)).tolist(), "T_EF_CB": np.eye(4).tolist()}))
    with pytest.raises(ArtifactError, match=r"handeye.json: key T_R_K = list: rotation block"):
        calibration.read_handeye(path)
    path.write_text(json.dumps({"T_EF_CB": np.eye(4).tolist()}))
    with pytest.raises(ArtifactError, match="handeye.json: key T_R_K is missing"):
        calibration.read_handeye(path)


def test_dataset_meta_is_written_last_and_arrays_are_memory_mapped(tmp_path):
    arrays = {"rgb": np.zeros((2, 4, 5, 3), np.uint8), "depth": np.ones((2, 4, 5), np.uint16),
              "targets_2d": np.zeros((2, 3, 2)), "targets_3d": np.zeros((2, 3, 3)), "visible": np.ones((2, 3), bool)}
    meta = {"session": "train", "frames": [0, 1], "electrodes": ["a", "b", "c"],
            "crop_box": {"u0": 1, "v0": 2, "width": 5, "height": 4}, "scale": 1.0, "input_size": [4, 5], "units": {}}
    dataset.write_dataset(tmp_path, arrays, meta)
    ds = dataset.read_dataset(tmp_path)
    assert isinstance(ds["depth"], np.memmap) and ds["meta"]["frames"] == [0, 1]
    assert dataset.crop_box_of(ds["meta"]) == (1, 2, 5, 4)
    (tmp_path / "meta.json").unlink()
    with pytest.raises(ArtifactError, match="meta.json: not found"):
        dataset.read_dataset(tmp_path)


def test_a_killed_writers_temporary_files_are_removed_and_a_live_ones_kept(tmp_path):
    """What SIGKILL leaves between an atomic write's temporary file and its rename is removed before a stage
    runs again (its writer is gone); the temporary file of a writer still running is kept."""
    import os
    import subprocess
    import sys

    from eegexp.artifacts import remove_stale_temporaries
    from eegexp.core.io import atomic_write_bytes

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    dead_pid = int(dead.stdout)  # ended: its pid names no running process (reused only after many more)
    (tmp_path / "frames").mkdir()
    (tmp_path / "frames" / "deeper").mkdir()
    stale = [tmp_path / f".best.pt.{dead_pid}.k2j4_x7q.tmp", tmp_path / "frames" / f".000001_depth.png.{dead_pid}.q9zz01ab.tmp",
             tmp_path / f".model.pt.{dead_pid}.link.tmp"]
    live = tmp_path / f".model.pt.{os.getpid()}.w2m8zq7x.tmp"
    others = [tmp_path / ".notes.tmp", tmp_path / f".notes.{dead_pid}.tmp",  # not an atomic write's
              tmp_path / "frames" / "deeper" / f".x.{dead_pid}.abcdefgh.tmp"]  # deeper than a session's frames/
    for p in [*stale, live, *others]:
        p.write_bytes(b"half")
    assert sorted(remove_stale_temporaries(tmp_path)) == sorted(stale)
    assert live.exists() and all(p.exists() for p in others) and not any(p.exists() for p in stale)
    made = atomic_write_bytes(tmp_path / "x.bin", b"whole")  # an atomic write leaves no temporary file of its own
    assert made.read_bytes() == b"whole"
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([live.name, *(p.name for p in others[:2]), "frames", "x.bin"])
