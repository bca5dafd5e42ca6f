"""The lab-wide cache: Snakemake's between-workflow cache (``--cache capture dataset train`` with
``SNAKEMAKE_OUTPUT_CACHE``) shared by results folders of one config. The shared study stores its datasets
and trainings there as it runs (tests/conftest.py); a study in a second folder takes them from it, makes
what the cache does not keep (its calibration and labels, the same as the first study's) and stores its
captures; a third folder takes those too. What the cache keeps comes back byte-identical."""

import json
import os

import numpy as np
import pandas as pd
import pytest

from eegexp.artifacts.layout import DATASET_ARRAYS, Layout
from tests.helpers import CACHED_RULES, STUDY_OVERRIDES, snakemake, snakemake_config

pytestmark = pytest.mark.e2e

RUN = "densenet121-d-2d"
RULES = ["capture", *CACHED_RULES]


def _study(results, targets_of, env):
    """The study's config in ``results`` run to ``targets_of(Layout)`` with the cache on; (layout, what it said)."""
    L = Layout(results / "tiny")
    config = ["--config", f"paths={{results: {results}}}", *snakemake_config(STUDY_OVERRIDES)]
    r = snakemake(["--cores", "2", "--cache", *RULES, *config, "--", *map(str, targets_of(L))], env=env)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return L, r.stdout + r.stderr, config


def test_other_results_folders_take_the_captures_datasets_and_trainings_from_the_cache(trained_study, tmp_path):
    root, _ = trained_study
    cache = root.parent.parent / f"{root.parent.name}-cache"
    env = {**os.environ, "SNAKEMAKE_OUTPUT_CACHE": str(cache)}
    A = Layout(root)

    def targets(L):
        return [L.dataset("train").meta, L.run(RUN).model, L.run(RUN).history]

    B, said, config = _study(tmp_path / "b", targets, env)  # captures made here and stored; dataset, training taken
    for f in [B.dataset("train").meta, *(B.dataset("train").array(n) for n in DATASET_ARRAYS), B.run(RUN).model]:
        assert f"Symlinking output file {f} from cache." in said, (f, said[-3000:])
        assert f.is_symlink() and f.resolve().parent == cache.resolve()
    assert f"Moving output file {B.capture('train').frames_csv} to cache." in said, said[-3000:]
    # what the first study made, byte for byte: its own outputs are the cache's files too
    for a, b in [(A.dataset("train").meta, B.dataset("train").meta), (A.run(RUN).model, B.run(RUN).model),
                 *((A.dataset("train").array(n), B.dataset("train").array(n)) for n in DATASET_ARRAYS)]:
        assert a.read_bytes() == b.read_bytes() and a.resolve() == b.resolve(), b
    # the jobs taken from the cache did not run here (their logs empty, no checkpoint of a training); the
    # calibration and the labels they read were made here, the same as the first study's
    assert B.log("train", RUN).read_text() == "" == B.log("dataset", "train").read_text()
    assert not B.run(RUN).last.exists() and "labels of 12 frames" in B.log("labels", "train").read_text()
    pd.testing.assert_frame_equal(pd.read_parquet(B.labels("train")), pd.read_parquet(A.labels("train")))
    assert json.loads(B.handeye.read_text()) == json.loads(A.handeye.read_text())
    meta = json.loads(B.dataset("train").meta.read_text())
    assert np.load(B.dataset("train").array("rgb"), mmap_mode="r").shape[0] == len(meta["frames"])

    C, said, _ = _study(tmp_path / "c", lambda L: [L.capture(s).frames_csv for s in ("calib", "train")], env)
    for s in ("calib", "train"):  # the captures B stored, taken whole: frames.csv, camera, images, truth
        for f in (C.capture(s).frames_csv, C.capture(s).camera_json):
            assert f"Symlinking output file {f} from cache." in said, (f, said[-3000:])
        for d in (C.capture(s).frames_dir, C.capture(s).truth_dir):  # a folder's files one by one
            assert f"Symlinking output file {d}/" in said, (d, said[-3000:])
        a, c = A.capture(s), C.capture(s)
        assert sorted(p.name for p in c.frames_dir.glob("*.png")) == sorted(p.name for p in a.frames_dir.glob("*.png"))
        for p in a.frames_dir.glob("*.png"):
            assert (c.frames_dir / p.name).read_bytes() == p.read_bytes(), p.name
        pd.testing.assert_frame_equal(pd.read_csv(c.frames_csv), pd.read_csv(a.frames_csv))
    assert C.log("capture", "train").read_text() == ""
    # and with the cache on, nothing is left to do
    for args in ([*config, "--", *map(str, targets(B))],
                 ["--config", f"paths={{results: {root.parent}}}", *snakemake_config(STUDY_OVERRIDES)]):
        r = snakemake(["-n", "--cache", *RULES, *args], env=env)
        assert "Nothing to be done" in r.stdout + r.stderr, r.stdout[-2000:]
