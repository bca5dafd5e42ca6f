"""The generated labels (``labels/``): every frame's electrodes, and their quality."""

from __future__ import annotations

import io
from pathlib import Path

import pandas as pd

from ..core.errors import ArtifactError
from ..core.io import atomic_write_bytes, read_csv, write_csv
from .spec import Column, FileSpec
from .tables import check_table

LABELS = FileSpec(
    "labels/{session}.parquet",
    "The reference annotation carried to every frame of a session by eq. (1) and (2): one row per frame "
    "and electrode, hidden electrodes included (as in the paper); where labels.fiducials, the reference's "
    "NAS, LPA and RPA as well, after the electrodes (their pixels projected; no normal, so visible means near "
    "the cloud).",
    columns=(
        Column("frame", "int", "", "frame number"),
        Column("electrode", "str", "", "electrode name (or NAS, LPA, RPA)"),
        Column("x", "float", "mm", "3D label in K"), Column("y", "float", "mm", "3D label in K"),
        Column("z", "float", "mm", "3D label in K"),
        Column("u", "float", "px", "pixel label: the nearest cloud point, projected (column; empty: no depth "
               "in the frame)", nullable=True),
        Column("v", "float", "px", "pixel label (row)", nullable=True),
        Column("visible", "bool", "", "the nearest point within labels.visible_max_distance_mm and facing K"),
        Column("distance_mm", "float", "mm", "3D label to its nearest cloud point", nullable=True),
    ),
    writer="labels",
    unique=("frame", "electrode"),
)
LABEL_COLUMNS = LABELS.column_names

QUALITY = FileSpec(
    "labels/quality.csv",
    "The paper's \"Gen. Labels\" rows: the generated test labels against the manual ones (and, on the "
    "simulator, the truth); one row per method, target and reference.",
    columns=(
        Column("method", "str", "", "how the labels were made: paper (eq. (2), the click, the nearest point's "
               "pixel), refined, refined+views, ...+projected, or manual (the manual labels)"),
        Column("used", "bool", "", "the labels the dataset uses (labels/test.parquet)"),
        Column("target", "str", "", "2d (px) or 3d (mm)"),
        Column("reference", "str", "", "manual, truth, or truth (manual labels)"),
        Column("mae", "float", "px / mm", "mean absolute error over all values", nullable=True),
        Column("mae_std", "float", "px / mm", "its standard deviation", nullable=True),
        Column("rmae", "float", "", "relative MAE: each output's MAE over its targets' std, mean over outputs",
               nullable=True),
        Column("rmae_std", "float", "", "its standard deviation over outputs", nullable=True),
        Column("acc", "float", "", "average Pearson correlation over outputs", nullable=True),
        Column("dist_mean", "float", "px / mm", "mean Euclidean distance", nullable=True),
        Column("dist_p95", "float", "px / mm", "95th percentile of the Euclidean distance", nullable=True),
        Column("n_values", "int", "", "values compared"),
        Column("n_outputs", "int", "", "outputs (electrodes x coordinates)"),
        Column("frames_flagged", "int", "", "test frames whose registration was not accepted (they keep eq. (2))"),
    ),
    writer="label_quality",
    unique=("method", "target", "reference"),
    notes=("Then one column `dist_{electrode}` per electrode: its mean distance.",),
)

SPECS = (LABELS, QUALITY)


def write_parquet(path: str | Path, df: pd.DataFrame) -> Path:
    """A table as parquet, atomically."""
    buf = io.BytesIO()
    df.to_parquet(buf, index=False)
    return atomic_write_bytes(path, buf.getvalue())


def read_parquet(path: str | Path, columns: list[str], spec: FileSpec | None = None,
                 names: list[str] | None = None) -> pd.DataFrame:
    path = Path(path)
    if not path.exists():
        raise ArtifactError(f"{path}: not found")
    try:
        df = pd.read_parquet(path)
    except Exception as e:  # pyarrow raises several types for a broken file
        raise ArtifactError(f"{path}: not a readable parquet file ({str(e).splitlines()[0]})") from None
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise ArtifactError(f"{path}: missing column(s) {missing}")
    return df if spec is None else check_table(df, spec.subset(columns), path, names)


def write_labels(path: str | Path, labels: pd.DataFrame) -> Path:
    return write_parquet(path, labels[LABEL_COLUMNS])


def read_labels(path: str | Path, names: list[str] | None = None) -> pd.DataFrame:
    """A labels table, checked (:data:`LABELS`); with ``names`` (``eegexp.config.target_names``: the cap's
    electrodes, and the fiducials where the labels carry them) every frame has exactly those."""
    path = Path(path)
    if not path.exists():
        raise ArtifactError(f"{path}: not found (run the labels stage)")
    df = read_parquet(path, LABEL_COLUMNS, LABELS, names)
    if names is not None:
        counts = df.groupby("frame")["electrode"].nunique()
        short = counts[counts < len(names)]
        if len(short):
            f = int(short.index[0])
            lacks = sorted(set(names) - set(df.loc[df["frame"] == f, "electrode"]))
            raise ArtifactError(f"{path}: frame {f} lacks electrode(s) {lacks}")
    return df


def write_quality(path: str | Path, table: pd.DataFrame) -> Path:
    return write_csv(path, table)


def read_quality(path: str | Path) -> pd.DataFrame:
    """quality.csv, checked: the rows of the labels the dataset uses (``used``), one per target and reference."""
    df = check_table(read_csv(path), QUALITY.subset(["method", "used", "target", "reference", "mae", "mae_std", "rmae",
                                                     "rmae_std", "acc"]), path)
    return df[df["used"] | (df["method"] == "manual")].reset_index(drop=True)
