"""Many phantoms: phantoms as their own capture sessions on one calibration, a reference
annotation per phantom, splits of several sessions, and the report's block per test split."""

import hashlib
import json

import numpy as np
import pandas as pd
import pytest
from omegaconf import OmegaConf

from eegexp.artifacts.capture import session_frames
from eegexp.artifacts.dataset import read_dataset, row_sessions, write_dataset
from eegexp.artifacts.labels import read_labels
from eegexp.artifacts.layout import Layout
from eegexp.config.composition import compose
from eegexp.core.errors import ConfigError
from eegexp.core.metrics import regression_metrics
from eegexp.learn.data import build_dataset, build_split, from_crop
from eegexp.reporting.splits import frame_errors, split_tables, verdict
from eegexp.stages.capture import capture
from eegexp.stages.reads import READS
from eegexp.workflow import config_digest
from tests.helpers import job_counts, snakemake

HEADS = ["experiment=heads"]


def test_a_digest_hashes_the_config_values_as_they_are():
    """A job's config digest is the hash of the resolved values it reads, every key included, the ones at
    their defaults too (the default splits, ``start_at_home: false``), but for the nulls: a null key means
    what its absence means, so a key added with a null default (a session's ``domains``) reruns nothing."""
    cfg = compose(["experiment=tiny"])
    reads = READS["capture"]
    nodes = {k.format(session="test"): OmegaConf.select(cfg, k.format(session="test")) for k in reads}
    values = {k: OmegaConf.to_container(n, resolve=True) if OmegaConf.is_config(n) else n for k, n in nodes.items()}
    session = values["capture.sessions.test"]
    assert session["phantom"] is None and session["domains"] is None and session["start_at_home"] is False

    def without_nulls(d):
        return {k: without_nulls(v) if isinstance(v, dict) else v for k, v in d.items() if v is not None}

    values = without_nulls(values)
    session = values["capture.sessions.test"]
    assert "domains" not in session and "domains" not in values["rig"]["sim"]
    want = hashlib.sha256(json.dumps(values, sort_keys=True, default=str).encode()).hexdigest()[:16]
    assert config_digest(cfg, reads, session="test") == want
    del session["start_at_home"]  # a key at its (non-null) default left out: another digest
    assert hashlib.sha256(json.dumps(values, sort_keys=True, default=str).encode()).hexdigest()[:16] != want
    assert config_digest(cfg, reads, session="test") != config_digest(
        compose(["experiment=tiny", "capture.sessions.test.start_at_home=true"]), reads, session="test")


@pytest.mark.parametrize("override, message", [
    (["dataset.splits.test.sessions=[test,b_test,c_test]", "dataset.splits.unseen.sessions=[small,large,d_test]"],
     "dataset.splits.unseen.unseen: phantom(s) ['d'] are in the training split too"),
    (["dataset.splits.test.sessions=[test,small]", "dataset.splits.unseen.sessions=[large]"],
     "dataset.splits.test.sessions: phantom(s) ['small'] are not in the training split"),
    (["dataset.splits.unseen.sessions=[small,large,b_test]"], "dataset.splits.unseen.sessions: 'b_test' is in split"),
    (["dataset.splits.test.sessions=[test,b]"], "dataset.splits.test.sessions: 'b' is in split 'train' too"),
    (["capture.sessions.b_test.reference_session=train"],
     "capture.sessions.b_test.reference_session: 'train' films phantom 'a', but 'b_test' films 'b'"),
    (["capture.sessions.b_test.reference_session=c_test"],
     "capture.sessions.b_test.reference_session: 'c_test' is itself labelled by 'c''s annotation"),
    (["capture.sessions.b.phantom=e", "capture.sessions.b_test.phantom=e"],
     "capture.sessions.b.phantom: 'e' is not a phantom of rig.sim.phantoms"),
    (["dataset.splits.train.unseen=true"], "dataset.splits.train.unseen: the training split's phantoms are the seen"),
    (["evaluate.split=seen"], "evaluate.split: 'seen' is not a split of dataset.splits (['train', 'test', 'unseen'])"),
])
def test_splits_and_references_that_mix_phantoms_are_refused(override, message):
    with pytest.raises(ConfigError) as e:
        compose([*HEADS, *override])
    assert message in str(e.value)


def test_the_heads_splits_never_share_a_phantom_between_train_and_unseen():
    cfg = compose(HEADS)
    phantom = {s: cfg.capture.sessions[s].phantom for s in cfg.capture.sessions if s != "calib"}
    train = {phantom[s] for s in cfg.dataset.splits.train.sessions}
    unseen = {phantom[s] for s in cfg.dataset.splits.unseen.sessions}
    seen_test = {phantom[s] for s in cfg.dataset.splits.test.sessions}
    assert train and unseen and not train & unseen
    assert seen_test == train  # every trained phantom is tested on poses it was not trained on
    assert not set(cfg.dataset.splits.train.sessions) & set(cfg.dataset.splits.test.sessions)
    # the phantoms differ in size: the unseen ones are the smallest and the largest head
    size = {p: (v.head.length_mm, v.head.breadth_mm) for p, v in cfg.rig.sim.phantoms.items()}
    assert min(size[p] for p in unseen) < min(size[p] for p in train)
    assert max(size[p] for p in unseen) > max(size[p] for p in train)
    gpu = compose(["experiment=heads_gpu"])  # the same study at the paper's settings
    assert gpu.dataset.splits == cfg.dataset.splits and gpu.rig.sim.phantoms == cfg.rig.sim.phantoms
    assert gpu.train.epochs == 300 and sum(gpu.capture.sessions[s].n_frames for s in gpu.dataset.splits.train.sessions) == 3000
    floor = compose(["experiment=heads_floor"])  # the labels' floor of the montages on the unseen phantoms
    assert floor.rig.sim.phantoms == cfg.rig.sim.phantoms and floor.localize.source == "labels"
    assert list(floor.localize.sessions) == list(cfg.dataset.splits.unseen.sessions)
    assert floor.labels.electrodes == "views" and floor.labels.refine.model == "fused"


def test_a_session_films_its_own_phantom_on_the_shared_rig(tmp_path):
    """Two sessions of experiment=heads: each one's truth is its phantom's head (sizes as configured) and
    colours, on the same camera and flange mount (one calibration serves both)."""
    statics, images = {}, {}
    for s in ("small", "large"):
        out = tmp_path / s
        cfg = compose([*HEADS, f"session={s}", f"out_dir={out}", f"capture.sessions.{s}.n_frames=1"])
        capture(cfg, progress=False)
        statics[s] = json.loads((out / "truth" / "static.json").read_text())
        images[s] = out
    for s, d in statics.items():
        head = compose(HEADS).rig.sim.phantoms[s].head
        assert d["phantom"] == s
        breadth, length = d["head"]["extents_mm"][:2]
        assert abs(length - head.length_mm) < 2.5 and abs(breadth - head.breadth_mm) < 2.5, d["head"]
    assert statics["small"]["T_R_K"] == statics["large"]["T_R_K"]
    assert statics["small"]["T_EF_H"] == statics["large"]["T_EF_H"]
    assert statics["small"]["electrodes_H"] != statics["large"]["electrodes_H"]


def test_the_heads_dag_annotates_each_phantom_and_evaluates_each_split(tmp_path):
    r = snakemake(["-n", "--config", *HEADS, f"paths={{results: {tmp_path}}}"])
    assert r.returncode == 0, r.stderr[-2000:]
    counts = job_counts(r.stdout)
    assert counts["capture"] == 11 and counts["annotate"] == 1 and counts["annotate_session"] == 5
    assert counts["labels"] == 10 and counts["dataset"] == 3 and counts["train"] == 6
    assert counts["evaluate"] == 6 and counts["evaluate_split"] == 6 and counts["report"] == 1
    L = Layout(tmp_path / "heads")
    assert str(L.reference_of("b")) in r.stdout and str(L.run("densenet121-d-3d").metrics_of("unseen")) in r.stdout
    assert str(L.report.splits_md) in r.stdout and str(L.report.splits_figure) in r.stdout


def test_refined_labels_model_each_phantom_from_its_own_annotation(tmp_path):
    """labels.refine with several phantoms: a phantom model per annotated session (rule phantom_session),
    and each session's labels use its reference session's model."""
    refined = "labels={refine: {method: colored, model: fused}, electrodes: views, pixel: project}"
    r = snakemake(["-n", "-p", "--config", *HEADS, refined, f"paths={{results: {tmp_path}}}"])
    assert r.returncode == 0, r.stderr[-2000:]
    counts = job_counts(r.stdout)
    assert counts["phantom"] == 1 and counts["phantom_session"] == 5 and counts["labels"] == 10
    L = Layout(tmp_path / "heads")
    labels_b_test = next(line for line in r.stdout.splitlines() if "-m eegexp.prefork labels " in line and "session=b_test" in line)
    assert f"labels.phantom={L.phantom_dir_of('b').path} " in labels_b_test
    labels_test = next(line for line in r.stdout.splitlines() if "-m eegexp.prefork labels " in line and "session=test " in line)
    assert f"labels.phantom={L.phantom} " in labels_test


def test_a_split_of_several_sessions_holds_each_ones_frames_in_one_crop(study, tmp_path):
    root, _ = study
    L = Layout(root)
    names = json.loads(L.dataset("train").meta.read_text())["electrodes"]
    labels = {s: read_labels(L.labels(s), names) for s in ("train", "test")}
    parts = [(session_frames(L.capture(s)), labels[s]) for s in ("train", "test")]
    arrays, meta = build_split("both", parts, labels["train"], names, 10, 0.5, progress=False)
    one = {s: build_dataset(session_frames(L.capture(s)), labels[s], labels["train"], names, 10, 0.5, progress=False)
           for s in ("train", "test")}
    assert meta["session"] == "both" and meta["crop_box"] == one["train"][1]["crop_box"]
    assert meta["frames"] == one["train"][1]["frames"] + one["test"][1]["frames"]
    assert meta["sessions"] == ["train"] * len(one["train"][1]["frames"]) + ["test"] * len(one["test"][1]["frames"])
    for k in arrays:
        np.testing.assert_array_equal(arrays[k], np.concatenate([one["train"][0][k], one["test"][0][k]]))
    # a split of one session is that session's dataset exactly (the paper's train and test)
    single = build_split("train", parts[:1], labels["train"], names, 10, 0.5, progress=False)
    assert single[1] == one["train"][1] and "sessions" not in single[1]
    write_dataset(tmp_path / "both", arrays, meta)
    assert row_sessions(read_dataset(tmp_path / "both")["meta"]) == meta["sessions"]


def test_frame_errors_of_another_camera_are_in_the_networks_units_as_the_metrics_are(rng):
    """A session of another camera: its predictions table is in that camera's image px, its errors (like
    evaluate's metrics) in the train camera's crop px, whatever the transfer's scale."""
    names, scale, origin = ["a", "b"], (1.165, 1.16), (140.3, 61.8)
    truth = rng.uniform(0, 40, (4, 2, 2))
    ds = {"meta": {"electrodes": names, "frames": [1, 2, 3, 4], "session": "x", "crop_box": {
        "u0": 140, "v0": 62, "width": 47, "height": 46}, "camera_transfer": {"scale": list(scale), "origin": list(origin)}},
          "targets_2d": truth}
    img = (truth + 2.0) * np.array(scale) + np.array(origin)  # 2 crop px off on both axes
    table = pd.DataFrame({"frame": np.repeat([1, 2, 3, 4], 2), "electrode": names * 4, "u": img[..., 0].ravel(),
                          "v": img[..., 1].ravel()})
    err, _ = frame_errors(table, ds, "2d")
    assert err == pytest.approx(2.0)


def test_frame_errors_average_to_the_metrics_mae_and_the_verdict_follows_the_frames(rng):
    """Per-frame errors from a predictions table (image px, sessions) against a split's targets (crop
    px) average to regression_metrics' MAE; the comparison of two inputs on the same frames finds the
    better one clearly better when it is better on every frame."""
    F, N, names = 12, 3, ["a", "b", "c"]
    box = {"u0": 100, "v0": 50, "width": 60, "height": 40}
    truth = rng.uniform(0, 40, (F, N, 2))
    sessions = ["p"] * 6 + ["q"] * 6
    ds = {"meta": {"electrodes": names, "frames": list(range(6)) * 2, "sessions": sessions, "session": "x",
                   "crop_box": box}, "targets_2d": truth}
    img = from_crop(truth, (100, 50, 60, 40))
    blocks, preds = {"unseen": False, "runs": {}}, {}
    for mod, noise in (("rgb", 4.0), ("d", 1.0)):
        pred = img + noise * np.sign(rng.standard_normal(img.shape))  # |error| = noise exactly
        preds[mod] = pred
        table = pd.DataFrame({"session": np.repeat(sessions, N), "frame": np.repeat(ds["meta"]["frames"], N),
                              "electrode": np.tile(names, F), "u": pred[..., 0].ravel(), "v": pred[..., 1].ravel()})
        err, rows = frame_errors(table.sample(frac=1.0, random_state=1), ds, "2d")  # row order is no matter
        g = regression_metrics(pred, img, names)
        assert err.mean() == pytest.approx(g["mae"]) and err == pytest.approx(noise)
        assert list(rows) == sessions
        m = {"arch": "densenet121", "modality": mod, "target": "2d", "unit": "px", "generated": g}
        blocks["runs"][f"densenet121-{mod}-2d"] = (m, err, rows)
    table, comp = split_tables({"unseen": {**blocks, "unseen": True}})
    assert set(table["phantoms"]) == {"unseen"} and set(table["n_phantoms"]) == {2}
    assert (table["mae_lo"] <= table["mae"]).all() and (table["mae"] <= table["mae_hi"]).all()
    c = comp.iloc[0]
    assert len(comp) == 1
    assert c["best"] == c["better"] == "d" and c["other"] == "rgb" and c["diff"] == pytest.approx(3.0)
    assert c["diff_lo"] > 0 and c["p_best"] == 1.0
    assert verdict(comp, table)[0].startswith("unseen, 2D, densenet121: D did best; D clearly better than RGB (by 3.00")

