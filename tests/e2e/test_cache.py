"""The lab-wide cache: Snakemake's between-workflow cache (``--cache capture dataset train`` with
``SNAKEMAKE_OUTPUT_CACHE``) shared by results folders of one config. The shared study stores its datasets
and trainings there as it runs (tests/conftest.py); a study in a second folder takes them from it and
stores its captures; a third takes those too. What the cache keeps comes back byte-identical; what it does
not (the calibration, the labels) is made again, the same."""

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

    B, said, _ = _study(tmp_path / "b", targets, env)  # captures made here and stored; dataset, training taken
    for f in [B.dataset("train").meta, *(B.dataset("train").array(n) for n in DATASET_ARRAYS), B.run(RUN).model]:
        assert f"Symlinking output file {f} from cache." in said, (f, said[-3000:])
        assert f.is_symlink() and f.resolve().parent == cache.resolve()
    assert f"Moving output file {B.capture('train').frames_csv} to cache." in said, said[-3000:]
    C, said, config = _study(tmp_path / "c", targets, env)  # the captures taken as well
    for s in ("calib", "train"):
        for f in (C.capture(s).frames_csv, C.capture(s).camera_json):
            assert f"Symlinking output file {f} from cache." in said, (f, said[-3000:])
        for d in (C.capture(s).frames_dir, C.capture(s).truth_dir):  # a folder's files one by one
            assert f"Symlinking output file {d}/" in said, (d, said[-3000:])
        a, c = A.capture(s), C.capture(s)
        assert sorted(p.name for p in c.frames_dir.iterdir() if p.suffix == ".png") == \
            sorted(p.name for p in a.frames_dir.iterdir() if p.suffix == ".png")
        for p in a.frames_dir.glob("*.png"):
            assert (c.frames_dir / p.name).read_bytes() == p.read_bytes(), p.name
        pd.testing.assert_frame_equal(pd.read_csv(c.frames_csv), pd.read_csv(a.frames_csv))
    # what the first study made, byte for byte: its own outputs are the cache's files too
    for a, c in [(A.dataset("train").meta, C.dataset("train").meta), (A.run(RUN).model, C.run(RUN).model),
                 *((A.dataset("train").array(n), C.dataset("train").array(n)) for n in DATASET_ARRAYS)]:
        assert a.read_bytes() == c.read_bytes() and a.resolve() == c.resolve(), c
    # the jobs taken from the cache did not run here (their logs empty, no checkpoint of a training); the
    # calibration and the labels they read were made here, from the cached captures, the same
    assert C.log("train", RUN).read_text() == "" == C.log("dataset", "train").read_text() == C.log("capture", "train").read_text()
    assert not C.run(RUN).last.exists() and "labels of 12 frames" in C.log("labels", "train").read_text()
    pd.testing.assert_frame_equal(pd.read_parquet(C.labels("train")), pd.read_parquet(A.labels("train")))
    assert json.loads(C.handeye.read_text()) == json.loads(A.handeye.read_text())
    meta = json.loads(C.dataset("train").meta.read_text())
    assert np.load(C.dataset("train").array("rgb"), mmap_mode="r").shape[0] == len(meta["frames"])
    # and with the cache on, nothing is left to do in either folder
    for args in ([*config, "--", *map(str, targets(C))],
                 ["--config", f"paths={{results: {root.parent}}}", *snakemake_config(STUDY_OVERRIDES)]):
        r = snakemake(["-n", "--cache", *RULES, *args], env=env)
        assert "Nothing to be done" in r.stdout + r.stderr, r.stdout[-2000:]
