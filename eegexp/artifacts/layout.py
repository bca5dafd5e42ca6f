"""Every path of a study: ``Layout(root)`` for the experiment root ``results/E``, and a class per
folder (a capture session, a run, a dataset) for the files inside it.

Stages, the rig backends, the simulator, the annotation tool, the Snakefile's rules and the
config's default folders all take their paths from here (``conf/`` through the ``layout``
resolver), so a file is named in one place.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

SESSIONS = ("calib", "train", "test")  # every study's (capture.sessions may add sessions of other phantoms)
LABELLED_SESSIONS = ("train", "test")  # the head sessions: labels and datasets
DATASET_ARRAYS = ("rgb", "depth", "targets_2d", "targets_3d", "visible")
REPORT_FILES = ("table1.md", "table1.html", "table1.tex", "table1.csv", "calibration.md", "calibration.html",
                "latency.csv")
FIGURES = ("qualitative.png", "training_curves.png", "per_electrode.png")


@dataclass(frozen=True)
class Folder:
    """A folder of the study; the files in it are its properties."""

    path: Path

    def __post_init__(self):
        object.__setattr__(self, "path", Path(self.path))


@dataclass(frozen=True)
class CaptureDir(Folder):
    """``capture/{session}/``: the frames of one session and what the rig reported."""

    @property
    def session(self) -> str:
        return self.path.name

    @property
    def frames_csv(self) -> Path:
        return self.path / "frames.csv"

    @property
    def camera_json(self) -> Path:
        return self.path / "camera.json"

    @property
    def rig_json(self) -> Path:
        return self.path / "rig.json"

    @property
    def journal(self) -> Path:
        return self.path / "journal.jsonl"

    @property
    def frames_dir(self) -> Path:
        return self.path / "frames"

    def color_png(self, i: int) -> Path:
        return self.frames_dir / f"{int(i):06d}_color.png"

    def depth_png(self, i: int) -> Path:
        return self.frames_dir / f"{int(i):06d}_depth.png"

    def frame_pngs(self, i: int) -> tuple[Path, Path]:
        """Color and depth PNG of frame ``i``."""
        return self.color_png(i), self.depth_png(i)

    @property
    def truth_dir(self) -> Path:
        return self.path / "truth"

    @property
    def kept_dir(self) -> Path:
        """``.kept/``: a second name (a hard link) for every journaled frame's images, which a rerun takes them
        back from where the frames folder was removed (Snakemake removes a failed job's declared outputs)."""
        return self.path / ".kept"

    @property
    def truth_static(self) -> Path:
        return self.truth_dir / "static.json"

    @property
    def truth_poses(self) -> Path:
        return self.truth_dir / "poses.csv"

    @property
    def truth_electrodes(self) -> Path:
        return self.truth_dir / "electrodes.csv"

    @property
    def has_truth(self) -> bool:
        """A session with the simulator's truth (simulated, or replayed from a simulated one)."""
        return self.truth_electrodes.exists()


@dataclass(frozen=True)
class DatasetDir(Folder):
    """``dataset/{split}/``: the cropped arrays of a split's sessions (dataset.splits) and their meta."""

    @property
    def meta(self) -> Path:
        return self.path / "meta.json"

    def array(self, name: str) -> Path:
        if name not in DATASET_ARRAYS:
            raise KeyError(f"no dataset array {name!r} (known: {DATASET_ARRAYS})")
        return self.path / f"{name}.npy"


@dataclass(frozen=True)
class RunDir(Folder):
    """``runs/{arch}-{modality}-{target}/``: one trained network and its evaluation."""

    @property
    def name(self) -> str:
        return self.path.name

    @property
    def model(self) -> Path:
        return self.path / "model.pt"

    @property
    def best(self) -> Path:
        return self.path / "best.pt"

    @property
    def last(self) -> Path:
        return self.path / "last.pt"

    @property
    def history(self) -> Path:
        return self.path / "history.csv"

    @property
    def summary(self) -> Path:
        return self.path / "train.json"

    @property
    def metrics(self) -> Path:
        return self.path / "metrics.json"

    @property
    def predictions(self) -> Path:
        return self.path / "predictions.parquet"

    def metrics_of(self, split: str) -> Path:
        """The evaluation on a test split: ``metrics.json`` for test (Table 1), ``metrics.{split}.json`` else."""
        return self.metrics if split == "test" else self.path / f"metrics.{split}.json"

    def predictions_of(self, split: str) -> Path:
        return self.predictions if split == "test" else self.path / f"predictions.{split}.parquet"


@dataclass(frozen=True)
class CalibrationDir(Folder):
    """``calibration/``: the hand-eye result and its reports."""

    @property
    def handeye(self) -> Path:
        return self.path / "handeye.json"

    @property
    def report(self) -> Path:
        return self.path / "report.csv"

    @property
    def detections(self) -> Path:
        return self.path / "detections.csv"


@dataclass(frozen=True)
class AnnotationsDir(Folder):
    """``annotations/``: the reference frame marked once, the manual labels, a session's fiducials."""

    @property
    def reference(self) -> Path:
        return self.path / "reference.json"

    @property
    def manual(self) -> Path:
        return self.path / "manual.csv"

    @property
    def fiducials(self) -> Path:
        return self.path / "fiducials.json"


@dataclass(frozen=True)
class LabelsDir(Folder):
    """``labels/``: the generated labels of each session and their quality."""

    def labels(self, session: str) -> Path:
        return self.path / f"{session}.parquet"

    def registration(self, session: str) -> Path:
        return self.path / f"{session}.registration.csv"

    @property
    def quality(self) -> Path:
        return self.path / "quality.csv"

    @property
    def quality_figure(self) -> Path:
        return self.path / "quality_vs_rotation.png"

    @property
    def phantom(self) -> PhantomDir:
        return PhantomDir(self.path / "phantom")


@dataclass(frozen=True)
class PhantomDir(Folder):
    """``labels/phantom/``: the phantom's surface model and its electrodes, in the model frame."""

    @property
    def model(self) -> Path:
        return self.path / "model.ply"

    @property
    def electrodes(self) -> Path:
        return self.path / "phantom.json"


@dataclass(frozen=True)
class ReportDir(Folder):
    """``report/``: Table 1, the calibration table, latencies and figures."""

    def file(self, name: str) -> Path:
        if name not in REPORT_FILES:
            raise KeyError(f"no report file {name!r} (known: {REPORT_FILES})")
        return self.path / name

    @property
    def figures_dir(self) -> Path:
        return self.path / "figures"

    @property
    def splits_md(self) -> Path:
        """Every test split's block, where the study has splits beyond test."""
        return self.path / "splits.md"

    @property
    def splits_csv(self) -> Path:
        return self.path / "splits.csv"

    @property
    def splits_figure(self) -> Path:
        return self.figures_dir / "splits.png"

    @property
    def adapt_md(self) -> Path:
        """Where adapt.sessions has sessions: each shift's cost, and error against labelled frames."""
        return self.path / "adapt.md"

    @property
    def adapt_csv(self) -> Path:
        return self.path / "adapt.csv"

    @property
    def adapt_figure(self) -> Path:
        return self.figures_dir / "adapt.png"

    def figure(self, name: str) -> Path:
        if name not in FIGURES:
            raise KeyError(f"no figure {name!r} (known: {FIGURES})")
        return self.figures_dir / name


@dataclass(frozen=True)
class ExportDir(Folder):
    """``export/``: one frame's electrodes in the formats EEG software reads."""

    @property
    def bids_electrodes(self) -> Path:
        return self.path / "electrodes.tsv"

    @property
    def bids_coordsystem(self) -> Path:
        return self.path / "coordsystem.json"

    @property
    def elc(self) -> Path:
        return self.path / "electrodes.elc"

    @property
    def dig_fif(self) -> Path:
        return self.path / "electrodes-dig.fif"


@dataclass(frozen=True)
class TrackingDir(Folder):
    """``tracking/``: the study's runs in an MLflow store and as TensorBoard event files."""

    @property
    def runs(self) -> Path:
        return self.path / "runs.json"

    @property
    def store(self) -> Path:
        return self.path / "mlflow.db"

    @property
    def artifacts(self) -> Path:
        return self.path / "artifacts"

    @property
    def tensorboard(self) -> Path:
        return self.path / "tensorboard"


@dataclass(frozen=True)
class LocalizeDir(Folder):
    """``localize/{session}/``: a subject's montage from a session's frames."""

    @property
    def montage(self) -> Path:
        return self.path / "montage.csv"

    @property
    def registration(self) -> Path:
        return self.path / "registration.csv"

    @property
    def views(self) -> Path:
        return self.path / "views.csv"

    @property
    def summary(self) -> Path:
        return self.path / "montage.json"

    @property
    def accuracy(self) -> Path:
        return self.path / "accuracy.json"

    @property
    def bids_root(self) -> Path:
        return self.path / "bids"

    @property
    def elc(self) -> Path:
        return self.path / "montage.elc"

    @property
    def sfp(self) -> Path:
        return self.path / "montage.sfp"

    @property
    def dig_fif(self) -> Path:
        return self.path / "montage-dig.fif"

    @property
    def markdown(self) -> Path:
        return self.path / "montage.md"

    @property
    def figure(self) -> Path:
        return self.path / "montage.png"


def predictions_csv(folder: Path) -> Path:
    """The CSV ``eegexp predict`` writes in its folder (``predict/`` by default)."""
    return Path(folder) / "predictions.csv"


def adapt_variant(mode: str, k: int | None) -> str:
    """The folder name of an adaptation: ``{mode}-k{k}`` (``-kall``: every labelled frame)."""
    return f"{mode}-k{'all' if k is None else int(k)}"


def run_name(arch: str, modality: str, target: str) -> str:
    """The grid's name of a run (its folder under ``runs/``)."""
    return f"{arch}-{modality}-{target}"


def progress_file(output: Path) -> Path:
    """The annotation tool's progress beside the annotation it makes."""
    output = Path(output)
    return output.with_name(output.name + ".progress.json")


@dataclass(frozen=True)
class Layout:
    """The folders and files of one experiment under ``root`` (``paths.root``, e.g. ``results/tiny``)."""

    root: Path

    def __post_init__(self):
        object.__setattr__(self, "root", Path(self.root))

    # --- capture ---------------------------------------------------------------------------
    def capture(self, session: str) -> CaptureDir:
        return CaptureDir(self.root / "capture" / session)

    @property
    def captures(self) -> Path:
        """The folder of every capture session (``capture/``)."""
        return self.root / "capture"

    # --- calibration, annotations, labels ---------------------------------------------------
    @property
    def calibration(self) -> CalibrationDir:
        return CalibrationDir(self.root / "calibration")

    @property
    def handeye(self) -> Path:
        return self.calibration.handeye

    @property
    def calibration_report(self) -> Path:
        return self.calibration.report

    @property
    def annotations(self) -> AnnotationsDir:
        return AnnotationsDir(self.root / "annotations")

    @property
    def reference(self) -> Path:
        return self.annotations.reference

    def annotations_of(self, session: str) -> AnnotationsDir:
        """The folder of a session's own reference annotation: ``annotations/`` for train (the paper's),
        ``annotations/{session}/`` for a session of another phantom."""
        return self.annotations if session == "train" else AnnotationsDir(self.annotations.path / session)

    def reference_of(self, session: str) -> Path:
        return self.annotations_of(session).reference

    @property
    def manual(self) -> Path:
        return self.annotations.manual

    def manual_of(self, session: str) -> Path:
        """A session's manual labels: ``annotations/manual.csv`` for test (the paper's), else
        ``annotations/{session}/manual.csv``."""
        return self.manual if session == "test" else AnnotationsDir(self.annotations.path / session).manual

    @property
    def label_dir(self) -> LabelsDir:
        return LabelsDir(self.root / "labels")

    def labels(self, session: str) -> Path:
        return self.label_dir.labels(session)

    def registration(self, session: str) -> Path:
        return self.label_dir.registration(session)

    @property
    def label_quality(self) -> Path:
        return self.label_dir.quality

    @property
    def label_quality_figure(self) -> Path:
        return self.label_dir.quality_figure

    @property
    def phantom(self) -> Path:
        return self.label_dir.phantom.path

    def phantom_dir_of(self, session: str) -> PhantomDir:
        """The phantom model made from a session's own reference annotation: ``labels/phantom/`` for
        train, ``labels/phantom.{session}/`` for a session of another phantom."""
        return self.label_dir.phantom if session == "train" else PhantomDir(self.label_dir.path / f"phantom.{session}")

    @property
    def phantom_model(self) -> Path:
        return self.label_dir.phantom.model

    @property
    def phantom_electrodes(self) -> Path:
        return self.label_dir.phantom.electrodes

    # --- dataset, runs, report -----------------------------------------------------------------
    def dataset(self, session: str) -> DatasetDir:
        return DatasetDir(self.root / "dataset" / session)

    @property
    def runs_dir(self) -> Path:
        return self.root / "runs"

    def run(self, name: str) -> RunDir:
        return RunDir(self.runs_dir / name)

    def adapt_run(self, session: str, run: str, variant: str) -> RunDir:
        """A run of the grid carried to another domain (``eegexp adapt``): ``adapt/{session}/{run}/{variant}/``,
        a run folder like the grid's (variant: :func:`adapt_variant`)."""
        return RunDir(self.root / "adapt" / session / run / variant)

    @property
    def report(self) -> ReportDir:
        return ReportDir(self.root / "report")

    @property
    def tracking(self) -> TrackingDir:
        return TrackingDir(self.root / "tracking")

    # --- the tools beside the DAG -------------------------------------------------------------------
    @property
    def predict_dir(self) -> Path:
        return self.root / "predict"

    @property
    def export(self) -> ExportDir:
        return ExportDir(self.root / "export")

    def localize(self, session: str) -> LocalizeDir:
        """A subject's montage from a session's frames (``eegexp localize``)."""
        return LocalizeDir(self.root / "localize" / session)

    def multirun_dir(self, job: str) -> Path:
        return self.root / "multirun" / job

    def log(self, rule: str, key: str | None = None) -> Path:
        return self.root / "logs" / (f"{rule}.{key}.log" if key else f"{rule}.log")

    def benchmark(self, rule: str, key: str | None = None) -> Path:
        return self.root / "benchmarks" / (f"{rule}.{key}.tsv" if key else f"{rule}.tsv")

    # --- the whole study -----------------------------------------------------------------------------
    def study_outputs(self, runs: list[str], phantom: bool = False, localize: tuple[str, ...] = (),
                      tracking: bool = False) -> list[Path]:
        """Every file the DAG declares for a study with these runs (the Snakefile's outputs); ``phantom``:
        with the phantom stage's (labels.refine or labels.electrodes beyond the paper); ``localize``: the
        sessions whose montage it makes (localize.sessions); ``tracking``: with the tracking record
        (tracking.mlflow or tracking.tensorboard)."""
        out: list[Path] = []
        for s in SESSIONS:
            c = self.capture(s)
            out += [c.frames_csv, c.camera_json, c.rig_json, c.frames_dir, c.truth_dir]  # the simulator's study
        cal = self.calibration
        out += [cal.handeye, cal.report, cal.detections, self.reference, self.manual]
        out += [self.phantom_model, self.phantom_electrodes] if phantom else []
        out += [self.labels(s) for s in LABELLED_SESSIONS] + [self.registration(s) for s in LABELLED_SESSIONS]
        out += [self.label_quality, self.label_quality_figure]
        out += [f for s in LABELLED_SESSIONS for f in (self.dataset(s).meta, *map(self.dataset(s).array, DATASET_ARRAYS))]
        for r in runs:
            rd = self.run(r)
            out += [rd.model, rd.history, rd.summary, rd.metrics, rd.predictions]
        out += [self.report.file(n) for n in REPORT_FILES] + [self.report.figure(n) for n in FIGURES]
        out += [p for s in localize for d in [self.localize(s)] for p in (d.montage, d.markdown, d.figure, d.summary)]
        out += [self.tracking.runs] if tracking else []
        return out
