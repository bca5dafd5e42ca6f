"""A run of the grid (``runs/{arch}-{modality}-{target}/``): the trained network, its training
history, and its evaluation on the test frames.

``model.pt`` is written by train and read by evaluate and predict; its keys are declared here
once (:data:`MODEL`), so writer and readers agree.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Literal

import pandas as pd
from pydantic import NonNegativeFloat, NonNegativeInt, PositiveInt

from ..core.errors import ArtifactError
from ..core.io import atomic_link, atomic_write_bytes, read_csv, read_json, write_csv, write_json
from .annotations import POINT
from .jsonfiles import Finite, Strict
from .jsonfiles import read_model as read_json_model
from .labels import read_parquet, write_parquet
from .layout import RunDir
from .spec import Column, FileSpec, Key
from .tables import check_table

MODEL = FileSpec(
    "runs/{run}/model.pt",
    "The best-validation network with everything needed to use it (`torch.load(path, weights_only=True)`).",
    keys=(
        Key("state_dict", "dict[str, Tensor]", "the timm model's weights"),
        Key("config", "object", "the composed config of the training run"),
        Key("norm", "object", "input_mean, input_std (per channel), target_mean, target_std (per output)"),
        Key("electrodes", "list[str]", "the order of the outputs"),
        Key("crop_box", "object", "u0, v0, width, height: the dataset's window (px in K)"),
        Key("depth_camera", "object", "the intrinsics of the depth camera it learned on: on another camera's "
            "frames the crop is where the same window lies (learn.data.transfer_window)", required=False),
        Key("input_size", "[h, w]", "the network's input size (px)"),
        Key("epoch", "int", "the epoch of these weights"),
        Key("val_loss", "float", "their validation MSE (standardized targets)"),
        Key("arch", "str", "the grid's architecture name"),
        Key("timm_name", "str", "the timm model name"),
        Key("modality", "str", "rgb, d or rgbd"),
        Key("target", "str", "2d or 3d"),
        Key("in_chans", "int", "input channels"),
        Key("n_outputs", "int", "outputs: electrodes x 2 or x 3"),
    ),
    writer="train",
    notes=("`best.pt` (the same keys; `model.pt` is a hard link to it where the file system allows) and "
           "`last.pt` (the resumable checkpoint, below) lie beside it, so a killed or rerun training loses "
           "nothing.",),
)

RESUMABLE = ("model", "optimizer", "scheduler", "torch_rng", "numpy_rng")  # what a run resumes from

CHECKPOINT = FileSpec(
    "runs/{run}/last.pt",
    "The training's checkpoint after its latest epoch (`torch.load(path, weights_only=True)`): a killed run "
    "resumes from it, a finished one is restored from it and best.pt without training.",
    keys=(
        Key("fingerprint", "str", "the train stage's config sections (model, modality, target, train, dataset) "
            "hashed: a checkpoint of another config is not resumed"),
        Key("epoch", "int", "the epochs done"),
        Key("finished", "bool", "the last epoch is done"),
        Key("history", "list[object]", "history.csv's rows so far"),
        Key("best_val", "float", "the best validation MSE so far (best.pt's)"),
        Key("best_epoch", "int", "its epoch"),
        Key("model", "dict[str, Tensor]", "the weights after `epoch`", required=False),
        Key("optimizer", "object", "Adam's state", required=False),
        Key("scheduler", "object", "the learning-rate schedule's state", required=False),
        Key("torch_rng", "Tensor", "torch's CPU generator", required=False),
        Key("numpy_rng", "str", "the batch order's generator (JSON)", required=False),
    ),
    writer="train",
    notes=("Until the last epoch the checkpoint holds what a run resumes from (model, optimizer, scheduler, "
           "torch_rng, numpy_rng). A finished one drops them, as nothing resumes from it: the epoch's weights "
           "and Adam's state are three times the network's size (300 MB for a SE-ResNeXt50), and the kept "
           "weights are best.pt's.",),
)

HISTORY = FileSpec(
    "runs/{run}/history.csv",
    "One row per epoch.",
    columns=(
        Column("epoch", "int", "", "1, 2, ..."),
        Column("lr", "float", "", "learning rate of the epoch"),
        Column("train_loss", "float", "", "mean training MSE (standardized targets, training mode)"),
        Column("val_loss", "float", "", "validation MSE (standardized targets)"),
        Column("val_mae", "float", "px / mm", "validation MAE in the targets' units"),
        Column("seconds", "float", "s", "wall time of the epoch"),
    ),
    writer="train",
)
HISTORY_COLUMNS = HISTORY.column_names

SUMMARY = FileSpec(
    "runs/{run}/train.json",
    "The training run in a few numbers.",
    keys=(Key("run", "str", "run name"), Key("device", "str", "torch device"), Key("epochs", "int", "epochs"),
          Key("best_epoch", "int", "epoch of model.pt"), Key("best_val_loss", "float", "its validation MSE"),
          Key("mean_predictor_val_loss", "float", "what learning has to beat"),
          Key("train_frames", "int", "training frames"), Key("val_frames", "int", "validation frames"),
          Key("seconds", "float", "training time"), Key("unit", "str", "px or mm"),
          Key("precision", "str", "fp32, or the autocast dtype: bf16, fp16", required=False),
          Key("pretrained", "bool", "started from ImageNet weights"),
          Key("adapt", "object", "an adaptation's (adapt/{session}/{run}/{variant}/train.json): source (its "
              "model.pt), session, mode, k, freeze, labels (manual or generated), labels_file", required=False),
          Key("frames_trained", "list[int]", "an adaptation's: the frame ids it trained on", required=False),
          Key("frames_validated", "list[int]", "and those that chose its best epoch", required=False)),
    writer="train",
)

PREDICTIONS = FileSpec(
    "runs/{run}/predictions.parquet",
    "The network's output on every test frame: u, v (image px, 2D runs) or x, y, z (mm in K, 3D runs).",
    columns=POINT,
    writer="evaluate",
    unique=("frame", "electrode"),
    notes=("A 2D run has the columns frame, electrode, u, v; a 3D run frame, electrode, x, y, z.",),
)

SPLIT_PREDICTIONS = FileSpec(
    "runs/{run}/predictions.{split}.parquet",
    "The network's output on a test split of several sessions (`predictions.parquet` where the test "
    "split spans sessions): the columns of `predictions.parquet` and the session of each row.",
    columns=(Column("session", "str", "", "the capture session of the frame"), *POINT),
    writer="evaluate",
    unique=("session", "frame", "electrode"),
    notes=("A split of one session is written without the session column, as `predictions.parquet`.",),
)

METRICS = FileSpec(
    "runs/{run}/metrics.json",
    "The run on the test frames with the paper's metrics (eegexp/core/metrics.py).",
    keys=(
        Key("run", "str", "run name"), Key("arch", "str", "architecture"),
        Key("short", "str", "its short name in Table 1 (model.short)"),
        Key("modality", "str", "rgb, d or rgbd"), Key("target", "str", "2d or 3d"),
        Key("unit", "str", "px or mm"), Key("test_frames", "int", "frames evaluated"),
        Key("generated", "object", "vs the generated labels, the electrodes (Table 1's): mae, mae_std, rmae, "
            "rmae_std, acc, dist_mean, dist_p95, per_electrode, n_values, n_outputs"),
        Key("fiducials", "object", "the fiducials a model learned beside them (labels.fiducials) vs their generated "
            "labels: the same fields, per_electrode per fiducial", required=False),
        Key("manual", "object", "vs the manual labels (the same fields)", required=False),
        Key("truth", "object", "on the simulator, vs its true electrodes of each frame, hidden ones too (the same fields; "
            "2D in the network's units, as generated)", required=False),
        Key("latency_ms", "object", "device -> median batch-1 inference time (ms), on the dataset's inputs"),
        Key("runtimes", "list[object]", "per runtime (torch, torch_bf16, onnxruntime, onnxruntime_int8, openvino, "
            "openvino_int8) on the CPU: runtime, device, input, latency_ms at the paper's crop, mae vs the generated labels, "
            "speedup_vs_torch, mae_delta, setup_s (once before the first frame: the ONNX export, an int8 calibration)",
            required=False),
        Key("machine", "str", "where the runtimes were timed (torch's CPU kernel level and the cores): `runtime: auto` "
            "of predict and localize chooses from them on the same", required=False),
        Key("device", "str", "the torch device used"), Key("torch_threads", "int", "CPU threads"),
        Key("split", "str", "the test split (dataset.splits; absent: test)", required=False),
        Key("sessions", "list[str]", "its capture sessions, where it has several", required=False),
        Key("per_session", "object", "session -> its frames' MAE and dist_mean vs the generated labels, where "
            "the split has several", required=False),
    ),
    writer="evaluate",
    notes=("`metrics.{split}.json`: the same keys, for a test split other than test.",),
)

SPECS = (MODEL, CHECKPOINT, HISTORY, SUMMARY, PREDICTIONS, SPLIT_PREDICTIONS, METRICS)


def save_torch(path: str | Path, obj: dict) -> Path:
    buf = io.BytesIO()
    import torch  # here, not at import: the report and the docs read runs/ files without torch

    torch.save(obj, buf)
    return atomic_write_bytes(path, buf.getvalue())


def load_torch(path: Path, device="cpu", unreadable: str = "not a torch file", advice: str = ""):
    """``torch.load``, weights-only; a failure is one line, ``{path}: {unreadable} ({reason}){advice}``
    (torch's reasons run to a page: their first line, cut to 160 characters)."""
    try:
        import torch  # here, not at import: the report and the docs read runs/ files without torch

        return torch.load(path, map_location=device, weights_only=True)
    except FileNotFoundError:
        raise ArtifactError(f"{path}: not found (run the train stage)") from None
    except Exception as e:  # a torn file cannot happen (atomic writes), a foreign one can
        line = (str(e).strip().splitlines() or [type(e).__name__])[0]
        reason = line if len(line) <= 160 else line[:157] + "..."
        raise ArtifactError(f"{path}: {unreadable} ({reason}){advice}") from None


def write_model(path: str | Path, model: dict) -> Path:
    MODEL.require_keys(model, path, "the model file")
    return save_torch(path, model)


def write_checkpoint(path: str | Path, ck: dict) -> Path:
    """``last.pt``: an unfinished run's with its resumable state, a finished one's without it."""
    CHECKPOINT.require_keys(ck, path, "the checkpoint")
    missing = [] if ck["finished"] else [k for k in RESUMABLE if k not in ck]
    if missing:
        raise ArtifactError(f"{path}: an unfinished run's checkpoint lacks {missing}")
    return save_torch(path, {k: v for k, v in ck.items() if not (ck["finished"] and k in RESUMABLE)})


def read_checkpoint(path: str | Path, device="cpu") -> dict:
    """A ``last.pt``, weights-only, with its keys checked: ``finished`` (older checkpoints lack it: one
    without an optimizer's state is finished), and an unfinished one's resumable state."""
    path = Path(path)
    ck = load_torch(path, device, "unreadable checkpoint", "; delete it to start over")
    if not isinstance(ck, dict):
        raise ArtifactError(f"{path}: not a checkpoint of this project; delete it to start over")
    ck.setdefault("finished", "optimizer" not in ck)
    missing = [k for k in CHECKPOINT.required_keys if k not in ck]
    missing += [] if ck["finished"] else [k for k in RESUMABLE if k not in ck]
    if missing:
        raise ArtifactError(f"{path}: not a checkpoint of this project (no {missing}); delete it to start over")
    return ck


def publish_model(run_dir: str | Path) -> Path:
    """``model.pt`` := ``best.pt``, atomically: the declared output, restored from the kept best weights.
    A hard link (one copy on disk: a paper-size SE-ResNeXt50 is 100 MB); best.pt is only ever replaced
    whole, so model.pt keeps its bytes when a later training writes a new best.pt."""
    run = RunDir(Path(run_dir))
    if not run.best.exists():
        raise ArtifactError(f"{run.best}: missing; delete {run.last} to train {run.name} again")
    return atomic_link(run.best, run.model)


class RunFiles:
    """A run's folder as the training loop keeps it: ``last.pt`` to resume from, ``best.pt`` at each
    better validation loss, ``history.csv`` after each epoch, and at the end ``model.pt`` and ``train.json``."""

    def __init__(self, run_dir: str | Path):
        self.dir = RunDir(Path(run_dir))
        self.dir.path.mkdir(parents=True, exist_ok=True)

    @property
    def name(self) -> str:
        return self.dir.name

    def checkpoint(self, device="cpu") -> dict | None:
        """The last checkpoint (:func:`read_checkpoint`), or None where the run has none."""
        return read_checkpoint(self.dir.last, device) if self.dir.last.exists() else None

    def save_best(self, model: dict) -> None:
        write_model(self.dir.best, model)

    def save_epoch(self, checkpoint: dict, history: list[dict]) -> None:
        # the checkpoint first: history.csv never runs ahead of what a resumed run continues from
        write_checkpoint(self.dir.last, checkpoint)
        write_history(self.dir.history, history)

    def finish(self, history: list[dict], summary: dict) -> None:
        """model.pt and history.csv are the declared outputs, which Snakemake removes before a rerun;
        best.pt and last.pt are not, so a rerun of a finished run restores them without training."""
        publish_model(self.dir.path)
        write_history(self.dir.history, history)
        write_summary(self.dir.summary, summary)


def read_model(path: str | Path) -> dict:
    """A ``model.pt`` (or ``best.pt``), weights-only, with its keys checked."""
    path = Path(path)
    ck = load_torch(path, unreadable="not a model file")
    missing = [k for k in MODEL.required_keys if k not in ck]
    if missing:
        raise ArtifactError(f"{path}: not a model file of this project (no {missing})")
    return ck


def write_history(path: str | Path, history: list[dict]) -> Path:
    return write_csv(path, pd.DataFrame(history, columns=HISTORY_COLUMNS))


def read_history(path: str | Path) -> pd.DataFrame:
    return check_table(read_csv(path), HISTORY, path)


def write_summary(path: str | Path, summary: dict) -> Path:
    SUMMARY.require_keys(summary, path, "the training summary")
    return write_json(path, summary)


class SummaryFile(Strict):
    run: str
    device: str
    epochs: PositiveInt
    best_epoch: NonNegativeInt
    best_val_loss: Finite
    mean_predictor_val_loss: Finite
    train_frames: NonNegativeInt
    val_frames: NonNegativeInt
    seconds: NonNegativeFloat
    unit: Literal["px", "mm"]
    precision: Literal["fp32", "bf16", "fp16"] = "fp32"  # runs trained before train.precision: fp32
    pretrained: bool


def read_summary(path: str | Path) -> dict:
    """A run's train.json, checked (pydantic): how the run was trained, in a few numbers."""
    return read_json_model(path, SummaryFile).model_dump()


def write_predictions(path: str | Path, predictions: pd.DataFrame) -> Path:
    return write_parquet(path, predictions)


def read_predictions(path: str | Path, cols: list[str]) -> pd.DataFrame:
    """A run's predictions on a test split; a split of several sessions has their ``session`` column too."""
    import pyarrow.parquet as pq

    try:
        spanning = "session" in pq.read_schema(path).names
    except Exception:  # missing or unreadable: read_parquet names it
        spanning = False
    if spanning:
        return read_parquet(path, ["session", "frame", "electrode", *cols], SPLIT_PREDICTIONS)
    return read_parquet(path, ["frame", "electrode", *cols], PREDICTIONS)


def write_metrics(path: str | Path, metrics: dict) -> Path:
    METRICS.require_keys(metrics, path, "the metrics file")
    return write_json(path, metrics)


def read_metrics(path: str | Path) -> dict:
    d = read_json(path)
    missing = [k for k in ("run", "arch", "modality", "target", "generated") if k not in d]
    if missing:
        raise ArtifactError(f"{path}: missing key(s) {missing}")
    return d
