"""Composition and validation of the config tree (eegexp/config/)."""

import shutil
import subprocess
import sys

import pytest
from hydra.errors import HydraException
from omegaconf.errors import OmegaConfBaseException

from eegexp.config.composition import compose
from eegexp.core.errors import ConfigError
from tests.helpers import ROOT


def test_tiny_and_paper_compose():
    tiny = compose([])
    assert tiny.experiment_name == "tiny"
    assert tiny.paths.root == "results/tiny"
    assert tiny.capture.sessions.train.n_frames < 100
    paper = compose(["experiment=paper"])
    assert paper.experiment_name == "paper"
    s = paper.capture.sessions
    assert (s.calib.n_frames, s.train.n_frames, s.test.n_frames) == (50, 3000, 150)
    assert (paper.calibration.n_solve, paper.calibration.n_eval) == (40, 10)
    assert len(paper.eeg_cap.electrodes) == 8
    assert list(paper.capture.workspace.size) == [500, 500, 300]
    t = paper.train
    assert (t.epochs, t.batch_size, t.lr, t.lr_step_epochs, t.lr_gamma) == (300, 10, 1e-5, 50, 0.5)


def _leaves(node, prefix=()):
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _leaves(v, (*prefix, str(k)))
    else:
        yield prefix, node


def test_a_setting_is_declared_once(tmp_path):
    """A key's default is written in one place: a settings dataclass or the schema (then conf/ only chooses
    other values), or conf/ (then the schema gives its type and checks, and MISSING). No file of conf/'s
    groups or config.yaml spells out a default the schema already holds (the experiments may, to show a
    study whole). A default added again is caught here: conf/labels/default.yaml repeating a view setting."""
    import yaml
    from omegaconf import OmegaConf

    from eegexp.config import conf_dir
    from eegexp.config.schema import Config

    schema = OmegaConf.structured(Config)
    conf = conf_dir()

    def repeats(files, root=conf):
        found = []
        for f in files:
            rel = f.relative_to(root)
            section = rel.parts[:-1]  # a group's file is its section (config.yaml: the root)
            for path, value in _leaves(yaml.safe_load(f.read_text()) or {}):
                if not path or path[0] == "defaults" or (section + path)[0] == "hydra":
                    continue
                *parent, leaf = section + path
                node = OmegaConf.select(schema, ".".join(parent)) if parent else schema
                if not OmegaConf.is_config(node) or leaf not in node or OmegaConf.is_missing(node, leaf):
                    continue
                default = node[leaf]
                if (OmegaConf.to_container(default) if OmegaConf.is_config(default) else default) == value:
                    found.append(f"{rel}: {'.'.join(section + path)}")
        return found

    files = [f for f in sorted(conf.rglob("*.yaml")) if f.relative_to(conf).parts[0] not in ("experiment", "hydra")]
    assert len(files) > 10 and repeats(files) == []
    again = tmp_path / "labels" / "default.yaml"  # the same check on a file that repeats ViewSettings' default
    again.parent.mkdir()
    again.write_text((conf / "labels" / "default.yaml").read_text() + "views:\n  per_electrode: 25\n")
    assert repeats([again], tmp_path) == ["labels/default.yaml: labels.views.per_electrode"]


@pytest.mark.parametrize(
    "override, key",
    [
        ("capture.sessions.train.n_frames=-3", "capture.sessions.train.n_frames"),
        ("capture.workspace.size=[500,0,300]", "capture.workspace.size[1]"),
        ("rig.backend=warp_drive", "rig.backend"),
        ("rig.limits.orientation.limits_deg=[10,10,120]", "rig.limits.orientation.limits_deg[2]"),
        ("capture.png_compression=12", "capture.png_compression"),
        ("calibration.n_solve=60", "calibration.n_solve"),
        ("calibration.select=magic", "calibration.select"),
        ("eeg_cap.electrodes=[]", "eeg_cap.electrodes"),
        ("capture.workspace.center=[1,2]", "capture.workspace.center"),
    ],
)
def test_range_errors_name_the_key(override, key):
    with pytest.raises(ConfigError) as e:
        compose([override])
    assert str(e.value).startswith(key)


def test_type_errors_and_unknown_groups_fail_at_composition():
    with pytest.raises((HydraException, OmegaConfBaseException)) as e:
        compose(["capture.sessions.train.n_frames=many"])
    assert "n_frames" in str(e.value) or "n_frames" in str(e.value.__cause__)
    with pytest.raises(HydraException, match="rig/mars"):
        compose(["rig=mars"])
    with pytest.raises(ConfigError, match=r"^capture.no_such_key: no such key"):
        compose(["capture.no_such_key=1"])


@pytest.mark.parametrize("override, message", [
    ("+labels.serch_radius_px=3", "+labels.serch_radius_px: the config's sections take no new keys (a + adds one "
                                  "that nothing reads); did you mean labels.search_radius_px?"),
    ("labels.serch_radius_px=3", "labels.serch_radius_px: no such key; did you mean labels.search_radius_px?"),
    ("++train.epoch=3", "++train.epoch: the config's sections take no new keys (a + adds one that nothing reads); "
                        "did you mean train.epochs?"),
    ("capture.sessions.test.nframes=3", "capture.sessions.test.nframes: no such key; did you mean "
                                        "capture.sessions.test.n_frames?"),
])
def test_a_mistyped_or_added_key_is_refused_naming_the_nearest(override, message):
    with pytest.raises(ConfigError) as e:
        compose([override])
    assert str(e.value) == message


def test_a_key_added_past_the_command_line_is_refused_too():
    """A key that reaches a tree some other way (a config saved as plain YAML and edited) is refused by
    validation."""
    from omegaconf import OmegaConf

    from eegexp.config.validation import validate

    cfg = OmegaConf.create(OmegaConf.to_container(compose([]), resolve=False))
    cfg.labels.serch_radius_px = 3
    with pytest.raises(ConfigError, match="labels.serch_radius_px: no such key; did you mean labels.search_radius_px"):
        validate(cfg)


def test_submitit_launcher_composes_for_the_training_sweep():
    """hydra/launcher=eegexp_slurm: the training sweep as a SLURM array (hydra-submitit-launcher)."""
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher", reason="pip install -e '.[cluster]'")
    from hydra import compose as h_compose
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    from eegexp.config import conf_dir

    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = h_compose(config_name="config", return_hydra_config=True,
                        overrides=["hydra/launcher=eegexp_slurm", "experiment=paper"])
    launcher = cfg.hydra.launcher
    assert launcher._target_ == "hydra_plugins.hydra_submitit_launcher.submitit_launcher.SlurmLauncher"
    assert launcher.gpus_per_node == 1 and launcher.array_parallelism == 12 and launcher.timeout_min == 720
    assert launcher.submitit_folder.endswith("/.submitit/%j")


def test_conf_dir_is_found_or_named_in_one_line(tmp_path, monkeypatch):
    """A non-editable install has no conf/ beside the package: $EEGEXP_CONF or ./conf point at it,
    else one line says how."""
    import eegexp.config.tree as comp

    shutil.copytree(comp.conf_dir(), tmp_path / "myconf")
    monkeypatch.setattr(comp, "__file__", str(tmp_path / "site-packages" / "eegexp" / "config" / "tree.py"))
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("EEGEXP_CONF", str(tmp_path / "myconf"))
    assert comp.conf_dir() == (tmp_path / "myconf").resolve()
    monkeypatch.delenv("EEGEXP_CONF")
    with pytest.raises(ConfigError, match=r"conf/: no config tree found .* set EEGEXP_CONF=/path/to/eegexp/conf"):
        comp.conf_dir()
    (tmp_path / "conf").symlink_to(tmp_path / "myconf")
    assert comp.conf_dir() == (tmp_path / "myconf").resolve()


@pytest.mark.parametrize("overrides, folder", [
    ([], "annotations"),
    (["annotate_ui.capture_dir=results/heads/capture/b"], "annotations/b"),  # b is annotated on its own frames
    (["annotate_ui.capture_dir=results/heads/capture/b_test"], "annotations"),  # labelled by b's: nothing of its own
    (["annotate_ui.capture_dir=results/heads/capture/train"], "annotations"),
    (["annotate_ui.capture_dir=results/heads/capture/b", "annotate_ui.mode=manual"], "annotations"),
    (["annotate_ui.capture_dir=/elsewhere/capture/b"], "annotations"),  # not this study's session
])
def test_the_annotation_tool_writes_a_phantoms_reference_where_its_rule_reads_it(overrides, folder):
    from pathlib import Path

    from eegexp.artifacts.layout import Layout
    from eegexp.stages import STAGES

    cfg = compose(["experiment=heads", "paths.results=results", *overrides])
    # out_dir's default, which the Hydra app resolves through ${hydra:job.name}
    assert STAGES["annotate-ui"].out_dir(Layout(Path(cfg.paths.root)), cfg) == Path("results/heads") / folder


def test_hydra_mode_is_found_wherever_a_file_or_override_could_set_it(tmp_path):
    """A stage app skips Hydra's extra composition (eegexp.speedups.compose_once) only where nothing can set
    hydra.mode: the real tree, and a tree whose only `mode:` keys are other packages'; any file that holds
    hydra.mode at its package, or an override of it or of the search path, keeps Hydra's own."""
    from pathlib import Path

    from eegexp.speedups import may_set_hydra_mode
    from eegexp.stages import CONF_PATH

    assert not may_set_hydra_mode(["experiment=paper", "hydra/launcher=eegexp_slurm", "hydra.launcher.cpus_per_task=1"],
                                  Path(CONF_PATH))
    for o in ("hydra.mode=MULTIRUN", "++hydra.mode=RUN", "hydra.searchpath=[file:///x]"):
        assert may_set_hydra_mode([o], Path(CONF_PATH)), o
    conf = tmp_path / "conf"
    (conf / "capture").mkdir(parents=True)
    (conf / "hydra" / "launcher").mkdir(parents=True)
    (conf / "config.yaml").write_text("ui:\n  mode: auto\nhydra:\n  job:\n    chdir: false\n")
    (conf / "capture" / "default.yaml").write_text("mode: stop_and_go\n")
    (conf / "hydra" / "launcher" / "mine.yaml").write_text("mode: fast\n")  # hydra.launcher.mode
    assert not may_set_hydra_mode([], conf)
    for rel, text in [("config.yaml", "hydra:\n  mode: MULTIRUN\n"),
                      ("experiment/sweep.yaml", "# @package _global_\nhydra:\n  mode: MULTIRUN\n"),
                      ("capture/sweep.yaml", "# @package hydra\nmode: MULTIRUN\n"),
                      ("hydra/mine.yaml", "mode: MULTIRUN\n"),
                      ("experiment/more.yaml", "# @package _global_\nhydra:\n  searchpath: [pkg://other]\n")]:
        f = conf / rel
        before = f.read_text() if f.exists() else None
        f.parent.mkdir(exist_ok=True)
        f.write_text(text)
        assert may_set_hydra_mode([], conf), rel
        f.write_text(before) if before is not None else f.unlink()


COUNT_COMPOSES = """
import sys
from hydra._internal.hydra import Hydra
from eegexp.stages import report
results, count, get_mode, compose_config = sys.argv[1], [], Hydra.get_mode, Hydra.compose_config
Hydra.compose_config = lambda self, *a, **k: count.append(1) or compose_config(self, *a, **k)
for extra in ([], ["hydra.mode=RUN"]):
    Hydra.get_mode = get_mode
    sys.argv = ["report", f"paths.results={results}", *extra]
    try:
        report.main()
    except SystemExit as e:
        assert e.code == 1, e.code  # no metrics.json: the report stage's error, after the composition
    print(len(count))
    count.clear()
"""


def test_a_stage_app_composes_the_config_once(tmp_path):
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-c", COUNT_COMPOSES, str(tmp_path)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "no */metrics.json" in r.stderr, r.stderr[-2000:]
    assert r.stdout.split() == ["1", "2"]  # once; twice where an override names hydra.mode (Hydra's get_mode)


@pytest.mark.parametrize("override, message", [
    ("dataset.splits.subject.sessions=[subject_test,subject]", "adapt.sessions.subject: split 'subject' holds "
                                                               "'subject' itself; the frames adapted on would be test frames"),
    ("adapt.sessions.subject=train", "adapt.sessions.subject: 'train' is not a test split of dataset.splits"),
    ("adapt.runs=[seresnext50-rgb-2d]", "adapt.runs: 'seresnext50-rgb-2d' is not a run of the grid"),
])
def test_an_adaptation_never_tests_on_the_frames_it_adapts_on(override, message):
    """experiment=adapt's DAG: each shifted session is tested on a split of other sessions, with runs of the grid."""
    with pytest.raises(ConfigError) as e:
        compose(["experiment=adapt", override])
    assert str(e.value).startswith(message), str(e.value)


def hydras_own(overrides, config_dir=None):
    """Hydra's own composition with every override (no tree kept, no value set after it), validated."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    from eegexp.config.tree import conf_dir
    from eegexp.config.validation import validate

    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(config_dir or conf_dir()), version_base="1.3"):
        return validate(hydra_compose(config_name="config", overrides=list(overrides)))


def test_compose_keeps_the_tree_of_its_group_choices_and_sets_the_values_as_hydra_does(tmp_path, monkeypatch):
    """``compose`` has Hydra compose the tree of the overrides that choose config groups once a process, and
    sets the values on a copy: every key equal to Hydra's own composition with all of them (a value before
    the group it lies in, one set twice), a bad value refused as before, the trees handed out independent,
    and a changed file of conf/ composed again."""
    from omegaconf import OmegaConf

    import eegexp.config.composition as composition
    from eegexp.config.tree import conf_dir

    calls = []
    hydra_compose = composition.hydra_compose
    monkeypatch.setattr(composition, "hydra_compose", lambda **k: calls.append(k["overrides"]) or hydra_compose(**k))
    monkeypatch.setattr(composition, "_COMPOSED", {})
    cases = [[], ["session=test", "capture.sessions.test.n_frames=4", "model=seresnext50"],
             ["capture.sessions.small.n_frames=4", "experiment=heads", "seed=3"],
             ["experiment=adapt_shifts", "adapt.method.k=null", "train.epochs=3", "train.epochs=4"]]
    for ov in cases:
        assert OmegaConf.to_container(compose(ov)) == OmegaConf.to_container(hydras_own(ov)), ov
    assert calls == [[], ["model=seresnext50"], ["experiment=heads"], ["experiment=adapt_shifts"]]
    a = compose(["session=test", "seed=5"])  # values alone: the tree of no group choice, kept
    a.seed = 99
    assert compose(["session=test"]).seed == 0 and compose(["model=seresnext50"]).model.arch == "seresnext50"
    assert len(calls) == 4
    with pytest.raises(ConfigError, match=r"capture.sessions.test.n_frames: -1 must be >= 1"):
        compose(["capture.sessions.test.n_frames=-1"])
    conf = tmp_path / "conf"
    shutil.copytree(conf_dir(), conf)
    assert compose([], config_dir=conf).experiment_name == "tiny"
    text = (conf / "experiment" / "tiny.yaml").read_text()
    (conf / "experiment" / "tiny.yaml").write_text(text.replace("experiment_name: tiny", "experiment_name: tiny2"))
    assert compose([], config_dir=conf).experiment_name == "tiny2" and len(calls) == 6


def test_a_jobs_values_set_on_its_groups_tree_give_the_tree_hydra_composes(tmp_path):
    """The workflow composes once for each choice of config groups and sets a job's values (its session,
    split, adaptation) on that tree: every key equal to Hydra's own composition with all of them, so the
    jobs' digests, and what reruns, are as before; a bad value is refused as composing refuses it."""
    from pathlib import Path

    from omegaconf import OmegaConf

    from eegexp.config.composition import is_value_override
    from eegexp.config.tree import groups
    from eegexp.workflow import WorkflowCache

    base = Path(__file__).resolve().parents[2]
    over = ["experiment=adapt_shifts", f"paths.results={tmp_path}"]
    cache = WorkflowCache(base, over, tmp_path / "cache")
    g = groups(base / "conf")
    jobs = [("session=camera_pool",), ("evaluate.split=light",),
            ("model=densenet121", "adapt.method.k=null", "modality=rgbd", "adapt.method.mode=scratch",
             "session=wall_pool", "evaluate.split=wall", "target=3d")]
    assert [is_value_override(e, g) for e in ("model=densenet121", "session=x", "+seed=1", "hydra.job.name=x",
                                              "model@other=densenet121", "adapt.method.k=null")] == [
        False, True, False, False, False, True]
    for extra in jobs:
        fast = OmegaConf.to_container(cache.compose(extra), resolve=False)
        assert fast == OmegaConf.to_container(hydras_own([*over, *extra]), resolve=False), extra
    assert cache.compose(jobs[2]).adapt.method.k is None
    with pytest.raises(ConfigError, match="session"):
        cache.compose(("session=nosuch",))
    with pytest.raises(ConfigError, match="adapt.method.kk"):
        cache.compose(("adapt.method.kk=3",))


def test_what_each_stage_reads_is_a_key_of_the_tree_and_in_no_jobs_code():
    """READS names every stage of the registry and only those, each key one the composed tree has (a
    misspelt key would hash nothing and rerun nothing); and no stage's code closure holds the module, so
    declaring a new key there reruns only the jobs whose digests the key's value changes."""
    from omegaconf import OmegaConf

    from eegexp.stages import STAGES
    from eegexp.stages.reads import READS
    from eegexp.workflow import stage_closure

    assert list(READS) == list(STAGES)
    cfg = compose(["experiment=heads"])
    for stage, keys in READS.items():
        for key in keys:
            node = OmegaConf.select(cfg, key.format(session="train"), default=KeyError)
            assert node is not KeyError, (stage, key)
    reads = [p for s in STAGES.values() for p in stage_closure(s.module) if p.name == "reads.py"]
    assert not reads, reads


def test_the_stage_apps_that_import_torch_are_told_from_their_code():
    """A run's prefork server imports torch first only where one of its jobs' stage apps imports it when
    loaded: a training's and an evaluation's do; a capture's, a dataset's, the report's and the montage's do
    not (the last two import it only in functions the report never calls, or a montage of labels)."""
    from eegexp.workflow import imports_torch

    assert imports_torch("eegexp.stages.train") and imports_torch("eegexp.stages.evaluate")
    assert not any(imports_torch(f"eegexp.stages.{s}") for s in ("capture", "dataset", "report", "localize"))
    assert not imports_torch("eegexp.artifacts.runs")  # torch.load inside its readers
    assert imports_torch("eegexp.learn.models")
    # as Python finds it: the four light apps loaded, torch is not
    code = ("import sys; import eegexp.stages.capture, eegexp.stages.dataset, eegexp.stages.report, "
            "eegexp.stages.localize; print(sorted(m for m in sys.modules if m.split('.')[0] == 'torch'))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0 and r.stdout.strip() == "[]", r.stdout[-500:] + r.stderr[-2000:]


def test_fiducial_views_without_the_phantom_that_fuses_them_are_refused():
    """labels.fiducial_views is the phantom stage's to fuse: with the paper's labels (no refinement, the
    click's electrodes) it would change nothing, so it is one error naming the keys that use it."""
    with pytest.raises(ConfigError, match=r"^labels.fiducial_views: 5 frames' fiducials are fused by the phantom "
                       r"stage, which labels use only with labels.refine.method"):
        compose(["labels.fiducial_views=5"])
    assert compose(["labels.fiducial_views=5", "labels.refine.method=icp"]).labels.fiducial_views == 5
    assert compose(["labels.fiducial_views=1"]).labels.fiducial_views == 1


def test_every_jobs_digest_is_the_same_in_any_results_folder_and_computed_once_for_them_all(tmp_path):
    """The workflow keeps the jobs' digests for every results folder of one config: computed apart, in two
    folders, each job's digest is the same (the values a job reads, the folder's path made ``<study>``), so a
    second folder of the config (a test's, a lab's second disk) composes nothing for them."""
    from pathlib import Path

    from eegexp.stages.reads import READS
    from eegexp.workflow import WorkflowCache

    base = Path(__file__).resolve().parents[2]
    jobs = [("capture", {"session": "train"}), ("capture", {"session": "test"}), ("labels", {"session": "train"}),
            ("phantom", {"session": "train"}), ("dataset", {"split": "test"}), ("localize", {"session": "train"}),
            ("train", {"arch": "densenet121", "modality": "rgbd", "target": "3d"}),
            ("evaluate", {"arch": "seresnext50", "modality": "d", "target": "2d", "split": "test"}), ("report", {})]
    names = {"session": "session", "arch": "model", "modality": "modality", "target": "target", "split": "evaluate.split"}

    def digests(cache):
        return [cache.digest(stage, READS[stage], tuple(f"{names[k]}={v}" for k, v in sorted(wc.items())), wc)
                for stage, wc in jobs]

    over = ["experiment=tiny", "capture.sessions.train.n_frames=12"]
    apart = [digests(WorkflowCache(base, [f"paths.results={tmp_path / d}", *over], tmp_path / f"cache-{d}")) for d in "ab"]
    assert apart[0] == apart[1]
    shared = WorkflowCache(base, [f"paths.results={tmp_path / 'c'}", *over], tmp_path / "cache-a")
    assert digests(shared) == apart[0] and not shared._composed  # taken from the first folder's, none composed
    other = digests(WorkflowCache(base, [f"paths.results={tmp_path / 'c'}", "experiment=tiny"], tmp_path / "cache-a"))
    assert other[0] != apart[0][0] and other[1] == apart[0][1]  # another config: the train capture's digest is another


def test_two_starts_of_one_config_keep_each_others_digests(tmp_path):
    """Two Snakemake starts of one config at once (two test workers, two folders, two sets of targets)
    each add their jobs' digests to one entry: the later write keeps the earlier's, so no start finds a
    job's digest gone and composes again."""
    from pathlib import Path

    from eegexp.stages.reads import READS
    from eegexp.workflow import WorkflowCache

    base = Path(__file__).resolve().parents[2]
    over = ["experiment=tiny"]
    a, b = (WorkflowCache(base, [f"paths.results={tmp_path / d}", *over], tmp_path / "cache") for d in "ab")
    da = a.digest("capture", READS["capture"], ("session=train",), {"session": "train"})  # a's job, saved
    db = b.digest("capture", READS["capture"], ("session=test",), {"session": "test"})  # b loaded before a saved
    later = WorkflowCache(base, [f"paths.results={tmp_path / 'c'}", *over], tmp_path / "cache")
    assert later.digest("capture", READS["capture"], ("session=train",), {"session": "train"}) == da
    assert later.digest("capture", READS["capture"], ("session=test",), {"session": "test"}) == db
    assert not later._composed
