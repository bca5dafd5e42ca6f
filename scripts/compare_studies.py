"""Compare two result trees of one experiment, e.g. before and after a refactoring: which files of
capture, calibration, annotations, labels and dataset are byte-identical, and how far the runs'
predictions differ.

    python scripts/compare_studies.py /tmp/before/results/tiny results/tiny
"""

import sys
from pathlib import Path

import pandas as pd

a, b = Path(sys.argv[1]), Path(sys.argv[2])
def files(root, sub):
    return {p.relative_to(root) for p in (root / sub).rglob("*") if p.is_file() and ".hydra" not in p.parts}
for sub in ["capture", "calibration", "annotations", "labels", "dataset"]:
    fa, fb = files(a, sub), files(b, sub)
    same = [f for f in fa & fb if (a / f).read_bytes() == (b / f).read_bytes()]
    diff = sorted(str(f) for f in fa & fb if (a / f).read_bytes() != (b / f).read_bytes())
    print(f"{sub}: {len(fa)} vs {len(fb)} files, {len(same)} byte-identical, differ: {diff[:12]}"
          f"{' ...' if len(diff) > 12 else ''}; only in the first: {sorted(map(str, fa - fb))[:5]}, "
          f"only in the second: {sorted(map(str, fb - fa))[:5]}")
# predictions
n, same, maxd = 0, 0, 0.0
for p in sorted((a / "runs").glob("*/predictions.parquet")):
    q = b / p.relative_to(a)
    x, y = pd.read_parquet(p), pd.read_parquet(q)
    n += 1
    if p.read_bytes() == q.read_bytes():
        same += 1
    cols = [c for c in x.columns if c not in ("frame", "electrode")]
    maxd = max(maxd, float((x[cols] - y[cols]).abs().max().max()))
    assert (x[["frame", "electrode"]] == y[["frame", "electrode"]]).all().all()
print(f"predictions: {n} runs, {same} byte-identical parquet files, max |difference| {maxd:g}")
for f in ["report/table1.md", "report/table1.csv", "labels/quality.csv", "calibration/report.csv"]:
    print(f, "identical" if (a / f).read_bytes() == (b / f).read_bytes() else "DIFFERS")
