"""How good the generated labels are (paper Table 1, "Gen. Labels" rows): the paper's metrics of
one table of electrode positions against others, in 2D (px) and 3D (mm in K)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..core.data import COORDS, to_array
from ..core.metrics import regression_metrics


def quality_table(generated: pd.DataFrame, references: dict[str, pd.DataFrame], names: list[str]) -> pd.DataFrame:
    """Metrics of the generated labels against each reference table, for 2D and 3D."""
    frames = np.sort(generated["frame"].unique())
    rows = []
    for target, cols in COORDS.items():
        gen = to_array(generated, frames, names, cols)
        for ref_name, ref in references.items():
            if not set(cols) <= set(ref.columns):
                continue
            m = regression_metrics(gen, to_array(ref, frames, names, cols), names)
            rows.append({"target": target, "reference": ref_name, **{k: v for k, v in m.items() if k != "per_electrode"},
                         **{f"dist_{n}": v for n, v in m["per_electrode"].items()}})
    return pd.DataFrame(rows)
