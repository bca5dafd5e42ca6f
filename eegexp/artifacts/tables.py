"""Validation of the tables of the contract (CSV and parquet) with pandera, from their specs: the
columns present, every value of its type and finite (unless the column is nullable), the row keys
unique and the frame numbers increasing. A failure is one :class:`ArtifactError` line naming the
file, the line (or row) and frame, the column and the value."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pandera.pandas as pa

from ..core.errors import ArtifactError
from .spec import Column, FileSpec

_WHAT = {"int": "a whole number", "float": "a finite number", "bool": "true or false", "str": "a name"}


def _values_ok(col: Column):
    """A vectorized check of one column's values (empty cells pass where the column is nullable)."""

    def check(s: pd.Series) -> pd.Series:
        missing = s.isna()
        if col.dtype in ("int", "float"):
            x = pd.to_numeric(s, errors="coerce") if s.dtype != bool else pd.Series(np.nan, index=s.index)
            ok = pd.Series(np.isfinite(x.to_numpy(dtype=float)), index=s.index)
            if col.dtype == "int":
                ok &= x == np.round(x)
        elif col.dtype == "bool":
            ok = s.map(lambda v: isinstance(v, (bool, np.bool_)))
        else:
            ok = s.map(lambda v: isinstance(v, str) and v != "")
        return ok | missing  # a missing value is pandera's not_nullable check

    return pa.Check(check, error=_WHAT[col.dtype])


def schema(spec: FileSpec, names: list[str] | None = None) -> pa.DataFrameSchema:
    """The pandera schema of a table spec; ``names``: the electrodes an ``electrode`` column may hold."""
    columns = {}
    for c in spec.columns:
        checks = [_values_ok(c)]
        if c.name == "electrode" and names is not None:
            checks.append(pa.Check.isin(list(names), error=f"one of {list(names)}"))
        columns[c.name] = pa.Column(checks=checks, nullable=c.nullable, required=True)
    checks = []
    if spec.increasing:
        col = spec.increasing
        checks.append(pa.Check(lambda df: pd.to_numeric(df[col], errors="coerce").diff().fillna(1) > 0,
                               error=f"{col} numbers increasing down the table"))
    return pa.DataFrameSchema(columns, checks=checks, unique=list(spec.unique) or None, strict=False)


def _show(v):
    """A value as the file has it: numpy scalars as Python's."""
    return v.item() if isinstance(v, np.generic) else v


def _line(path: Path, df: pd.DataFrame, i) -> str:
    where = f"line {int(i) + 2}" if path.suffix == ".csv" else f"row {int(i)}"
    if "frame" in df.columns:
        where += f" (frame {_show(df['frame'].iloc[int(i)])})"
    return where


def check_table(df: pd.DataFrame, spec: FileSpec, path: str | Path, names: list[str] | None = None) -> pd.DataFrame:
    """``df`` checked against ``spec``, with its columns cast to their types; else ArtifactError."""
    path = Path(path)
    missing = [c for c in spec.column_names if c not in df.columns]
    if missing:
        raise ArtifactError(f"{path}: missing column(s) {missing}")
    try:
        schema(spec, names).validate(df, lazy=True)
    except pa.errors.SchemaErrors as e:
        raise ArtifactError(_first_failure(path, df, e.failure_cases, spec)) from None
    out = df.copy()
    for c in spec.columns:
        if c.dtype == "int":
            out[c.name] = pd.to_numeric(out[c.name]).astype("int64")
        elif c.dtype == "float":
            out[c.name] = pd.to_numeric(out[c.name]).astype("float64")
        elif c.dtype == "bool":
            out[c.name] = out[c.name].astype(bool)
    return out


def _first_failure(path: Path, df: pd.DataFrame, fc: pd.DataFrame, spec: FileSpec) -> str:
    fc = fc.copy()
    fc["row"] = pd.to_numeric(fc["index"], errors="coerce")
    fc = fc.sort_values("row", kind="stable")
    r = fc.iloc[0]
    if pd.isna(r["row"]):
        return f"{path}: {r['check']} ({r['failure_case']})"
    i = int(r["row"])
    check = str(r["check"])
    if check == "multiple_fields_uniqueness":
        key = {c: _show(df[c].iloc[i]) for c in spec.unique}
        return f"{path}: {_line(path, df, i)}: {', '.join(f'{k} {v!r}' for k, v in key.items())} appears more than once"
    if r["column"] is None or r["schema_context"] == "DataFrameSchema":
        return f"{path}: {_line(path, df, i)}: the {check}"
    col = str(r["column"])
    what = "empty or NaN, a value is required" if check == "not_nullable" else f"not {check}"
    return f"{path}: {_line(path, df, i)}: column {col!r} = {_show(df[col].iloc[i])!r} is {what}"
