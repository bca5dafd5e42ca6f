"""The lab-wide cache: Snakemake's between-workflow cache (``--cache dataset train`` with
``SNAKEMAKE_OUTPUT_CACHE``) shared by two results folders of one config. The shared study stores its
datasets and trainings there as it runs (tests/conftest.py); a study in another folder takes them from
it, byte-identical, and makes only what the cache does not keep (the captures, the calibration, the
labels: docs/cluster.md says why captures are not cached)."""

import json
import os

import numpy as np
import pandas as pd
import pytest

from eegexp.artifacts.layout import DATASET_ARRAYS, Layout
from tests.helpers import CACHED_RULES, STUDY_OVERRIDES, snakemake, snakemake_config

pytestmark = pytest.mark.e2e

RUN = "densenet121-d-2d"


def test_a_second_results_folder_takes_the_datasets_and_trainings_from_the_cache(trained_study, tmp_path):
    root, _ = trained_study
    cache = root.parent.parent / f"{root.parent.name}-cache"
    env = {**os.environ, "SNAKEMAKE_OUTPUT_CACHE": str(cache)}
    A, B = Layout(root), Layout(tmp_path / "results" / "tiny")
    config = ["--config", f"paths={{results: {tmp_path / 'results'}}}", *snakemake_config(STUDY_OVERRIDES)]
    targets = ["--", str(B.dataset("train").meta), str(B.run(RUN).model), str(B.run(RUN).history)]
    plan = snakemake(["-n", "--cache", *CACHED_RULES, *config, *targets], env=env)
    assert plan.returncode == 0, plan.stderr[-3000:]
    r = snakemake(["--cores", "2", "--cache", *CACHED_RULES, *config, *targets], env=env)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    said = r.stdout + r.stderr
    for f in [B.dataset("train").meta, *(B.dataset("train").array(n) for n in DATASET_ARRAYS), B.run(RUN).model]:
        assert f"Symlinking output file {f} from cache." in said, (f, said[-3000:])
        assert f.is_symlink() and f.resolve().parent == cache.resolve()
    # what the first study made, byte for byte: its own outputs are the cache's files too
    for a, b in [(A.dataset("train").meta, B.dataset("train").meta), (A.run(RUN).model, B.run(RUN).model),
                 *((A.dataset("train").array(n), B.dataset("train").array(n)) for n in DATASET_ARRAYS)]:
        assert a.read_bytes() == b.read_bytes(), b
        assert a.resolve() == b.resolve()
    # the jobs it took from the cache did not run here (their logs empty, no checkpoint of a training);
    # the labels they read were made here, the same
    assert B.log("train", RUN).read_text() == "" == B.log("dataset", "train").read_text()
    assert not B.run(RUN).last.exists() and "labels of 12 frames" in B.log("labels", "train").read_text()
    pd.testing.assert_frame_equal(pd.read_parquet(B.labels("train")), pd.read_parquet(A.labels("train")))
    meta = json.loads(B.dataset("train").meta.read_text())
    assert np.load(B.dataset("train").array("rgb"), mmap_mode="r").shape[0] == len(meta["frames"])
    # and with the cache on, nothing is left to do in either folder
    for args in ([*config, *targets], ["--config", f"paths={{results: {root.parent}}}", *snakemake_config(STUDY_OVERRIDES)]):
        r = snakemake(["-n", "--cache", *CACHED_RULES, *args], env=env)
        assert "Nothing to be done" in r.stdout + r.stderr, r.stdout[-2000:]
