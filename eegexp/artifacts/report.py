"""The report (``report/``), rebuilt from cached artifacts alone, and the files of the tools beside
the DAG: ``predict/`` and ``export/``."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import pandas as pd

from ..core.errors import ArtifactError
from ..core.io import atomic_write_bytes, atomic_write_text, write_csv
from .annotations import POINT
from .spec import Column, FileSpec

TABLE1 = FileSpec(
    "report/table1.{md,tex,html,csv}",
    "The paper's Table 1 regenerated: a 2D and a 3D block, the Gen. Labels row first, then one row per "
    "architecture and modality of the grid (cfg.grid's order, model.short names); generated and manual "
    "column groups; each cell ours with the paper's number beside it; the best MAE of a block in bold.",
    columns=(
        Column("target", "str", "", "2d or 3d"),
        Column("row", "str", "", "Gen. Labels, or short name and modality (DN RGB, ...)"),
        Column("arch", "str", "", "architecture (empty for Gen. Labels)"),
        Column("modality", "str", "", "rgb, rgbd, d"),
        Column("gen_mae", "float", "px / mm", "vs the generated labels: MAE (then gen_mae_std, gen_rmae_e3, "
               "gen_rmae_e3_std, gen_acc)"),
        Column("man_mae", "float", "px / mm", "vs the manual labels: the same five (man_*)"),
        Column("paper_gen_mae", "float", "px / mm", "the paper's numbers: the same ten (paper_*)"),
    ),
    writer="report",
    notes=("table1.csv holds these columns; md, tex and html are the same cells typeset.",),
)
CALIBRATION = FileSpec(
    "report/calibration.{md,html}",
    "The hand-eye methods on the held-out pairs, beside the paper's QR24 result.",
    writer="report",
)
LATENCY = FileSpec(
    "report/latency.csv",
    "One row per run and runtime: batch-1 inference on the CPU at the paper's crop, and what the runtime "
    "changes on the test set.",
    columns=(Column("run", "str", "", "run name"),
             Column("runtime", "str", "",
                    "torch (fp32), torch_bf16 (bf16 autocast, channels_last), onnxruntime, onnxruntime_int8, openvino, "
                    "openvino_int8"),
             Column("device", "str", "", "where it ran"),
             Column("input", "str", "", "channels x height x width of the timed input"),
             Column("latency_ms", "float", "ms", "median batch-1 inference time"),
             Column("speedup_vs_torch", "float", "", "torch's latency / this one's", nullable=True),
             Column("mae", "float", "px or mm", "MAE vs the generated labels on the test frames"),
             Column("mae_delta", "float", "px or mm", "this MAE - torch's", nullable=True)),
    writer="report",
)
# an MAE with its bootstrap interval, as the split and adaptation tables give it
MAE_INTERVAL = (Column("mae", "float", "px / mm", "vs the generated labels"),
                Column("mae_lo", "float", "px / mm", "the interval's lower end (95 %)"),
                Column("mae_hi", "float", "px / mm", "its upper end"))
SPLITS = FileSpec(
    "report/splits.{md,csv}, report/figures/splits.png",
    "Where dataset.splits has test splits beyond test (experiment=heads): one row per test split and "
    "run, each MAE with its bootstrap interval (phantoms, then frames, resampled), and in splits.md the verdict "
    "(each modality against the best one on the same frames) and the per-electrode errors; the figure: each "
    "input's MAE per split with its interval.",
    columns=(Column("split", "str", "", "the test split"), Column("phantoms", "str", "", "seen or unseen"),
             Column("run", "str", "", "run name"), Column("modality", "str", "", "rgb, rgbd, d"),
             Column("target", "str", "", "2d or 3d"), Column("frames", "int", "", "frames of the split"),
             Column("n_phantoms", "int", "", "its phantoms (sessions)"),
             *MAE_INTERVAL,
             Column("dist_mean", "float", "px / mm", "mean Euclidean distance per electrode"),
             Column("per_phantom", "str", "", "each session's MAE: `session mae; ...`", nullable=True)),
    writer="report",
)
ADAPT = FileSpec(
    "report/adapt.{md,csv}, report/figures/adapt.png",
    "Where adapt.sessions names shifted sessions: in adapt.md what each test split costs the adapted runs of "
    "the grid unchanged (MAE and its ratio to the unshifted test's, 95 % intervals resampling frames), and per "
    "adaptation a row of adapt.csv: its error against its k, and its ratios to the reference's, the source's and "
    "the scratch run's (the same resampled frames); each against the generated labels and, on the simulator, "
    "against its truth (a block of adapt.md each); the figure: error against k (against the truth where there is one).",
    columns=(Column("session", "str", "", "the shifted session adapted on"), Column("run", "str", "", "the grid's run"),
             Column("target", "str", "", "2d or 3d"), Column("variant", "str", "", "source, {mode}-k{k}"),
             Column("mode", "str", "", "source, adapted, scratch, reference"),
             Column("k", "float", "", "labelled frames (source 0; reference: NaN, every frame)", nullable=True),
             Column("frames", "int", "", "test frames"),
             Column("frames_trained", "int", "", "the labelled frames it learned from (with validation; source 0)"),
             *MAE_INTERVAL,
             Column("vs_reference", "float", "", "MAE / the reference's (and _lo, _hi)", nullable=True),
             Column("vs_source", "float", "", "MAE / the source's (and _lo, _hi)", nullable=True),
             Column("vs_scratch", "float", "", "an adapted run's MAE / the scratch run's of its k (and _lo, _hi)",
                    nullable=True),
             Column("against", "str", "", "what the errors are measured against: generated (the labels) or truth "
                    "(the simulator's electrodes)")),
    writer="report",
)
FIGURE_FILES = FileSpec(
    "report/figures/{qualitative,training_curves,per_electrode}.png",
    "Fig. 2 of the paper (a test frame and its point cloud: manual green, generated red, predicted blue), "
    "the grid's training curves, and per-electrode errors.",
    writer="report",
)
PREDICT = FileSpec(
    "predict/predictions.csv",
    "`eegexp predict` on new frames: u, v (px) and x, y, z (mm in K) of each electrode "
    "(a 3D model's points projected, a 2D model's pixels given their depth).",
    columns=POINT,
    writer="predict",
)
EXPORT = FileSpec(
    "export/{electrodes.tsv,coordsystem.json,electrodes.elc,electrodes-dig.fif}",
    "`eegexp export`: one frame's electrodes for EEG software: BIDS (electrodes.tsv: name, x, y, z, type, "
    "material; coordsystem.json), ASA (.elc, mm), MNE DigMontage (-dig.fif, m); in K or MNE's head frame.",
    writer="export",
)

SPECS = (TABLE1, CALIBRATION, LATENCY, SPLITS, ADAPT, FIGURE_FILES, PREDICT, EXPORT)


def write_text(path: str | Path, text: str) -> Path:
    """A typeset table of the report (md, tex, html), atomically."""
    return atomic_write_text(path, text)


def write_table(path: str | Path, table: pd.DataFrame) -> Path:
    """table1.csv or latency.csv."""
    return write_csv(path, table)


def read_paper_table() -> pd.DataFrame:
    """The paper's Table 1, shipped as data (eegexp/data/paper_table1.csv)."""
    with resources.files("eegexp").joinpath("data/paper_table1.csv").open() as f:
        return pd.read_csv(f)


def write_figure(path: str | Path, fig, dpi: int = 100) -> Path:
    """A matplotlib figure as a PNG, atomically (a killed report leaves no torn image)."""
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return atomic_write_bytes(path, buf.getvalue())


def read_study_config(root: str | Path) -> dict:
    """The composed config of a study as its report job saw it (Hydra's ``report/.hydra/*/config.yaml``),
    else as one of its trainings did, else its first capture (a study still running)."""
    import yaml

    root = Path(root)
    found = next((f for pattern in ("report/.hydra/*/config.yaml", "runs/*/.hydra/*/config.yaml",
                                    "capture/*/.hydra/*/config.yaml") for f in sorted(root.glob(pattern))), None)
    if found is None:
        raise ArtifactError(f"{root}: no composed config (report/.hydra/*/config.yaml, nor a training's or a "
                            "capture's): no job of a study has run here")
    try:
        cfg = yaml.safe_load(found.read_text())
    except yaml.YAMLError as e:
        raise ArtifactError(f"{found}: not valid YAML ({str(e).splitlines()[0]})") from None
    if not isinstance(cfg, dict):
        raise ArtifactError(f"{found}: not a config (a YAML mapping)")
    return cfg
