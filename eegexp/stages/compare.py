"""Compare studies side by side: ``eegexp compare results/A results/B ...`` (or experiment names: ``eegexp
compare paper refined``).

Prints, and writes as ``compare.md`` and ``compare.html`` (``--out``; default ``results/compare/A-vs-B/``),
the config values that differ between the studies (each study's composed config, as its report job saw it)
and every run's metrics (Table 1's errors, the fiducials', latency, training) with each later study's
difference from the first (:mod:`eegexp.reporting.compare`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..artifacts.layout import Layout
from ..artifacts.report import read_study_config, write_text
from ..artifacts.runs import read_metrics, read_summary
from ..core.errors import ArtifactError, EegexpError
from ..reporting.compare import config_differences, metric_table, render_html, render_md

# keys that name where a study lives or which job read the config, not how the study was made
IGNORED = ("paths", "out_dir", "session", "model", "modality", "target", "hydra")


def study_root(arg: str) -> Path:
    """A study's folder: the path given, or ``results/<experiment name>``."""
    p = Path(arg)
    if p.is_dir():
        return p
    if Path("results", arg).is_dir():
        return Path("results", arg)
    raise ArtifactError(f"{arg}: no such study folder (nor results/{arg})")


def study_config(root: Path) -> dict:
    """The composed config of a study (:func:`eegexp.artifacts.report.read_study_config`), paths inside the
    study written relative to it, so that two studies' own folders do not count as a difference."""
    prefix = str(root.resolve())

    def relative(v):
        if isinstance(v, dict):
            return {k: relative(x) for k, x in v.items()}
        if isinstance(v, list):
            return [relative(x) for x in v]
        if isinstance(v, str):
            return v.replace(prefix, "<study>").replace(str(root), "<study>")
        return v

    return relative(read_study_config(root))


def study_runs(root: Path) -> dict[str, dict]:
    """Every evaluated run of a study: its metrics.json and train.json."""
    L = Layout(root)
    out = {}
    for m in sorted(root.glob("runs/*/metrics.json")):
        run = L.run(m.parent.name)
        out[m.parent.name] = {"metrics": read_metrics(m),
                              "train": read_summary(run.summary) if run.summary.exists() else {}}
    return out


def compare(studies: list[str], out: str | None = None) -> Path:
    roots = [study_root(s) for s in studies]
    names = [r.name for r in roots]
    if len(set(names)) < len(names):
        names = [f"{r.parent.name}/{r.name}" for r in roots]
    configs = {n: study_config(r) for n, r in zip(names, roots)}
    runs = {n: study_runs(r) for n, r in zip(names, roots)}
    diffs = config_differences(configs, IGNORED)
    metrics = metric_table(runs)
    md = render_md(names, diffs, metrics)
    folder = Path(out) if out else roots[0].parent / "compare" / "-vs-".join(r.name for r in roots)
    write_text(folder / "compare.md", md)
    write_text(folder / "compare.html", render_html(names, diffs, metrics))
    print(md)
    print(f"eegexp compare: {len(diffs)} config value(s) differ, {metrics['run'].nunique() if len(metrics) else 0} "
          f"run(s) compared -> {folder / 'compare.md'}, compare.html")
    return folder


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="eegexp compare", description=__doc__.split("\n\n")[0])
    p.add_argument("studies", nargs="+", help="study folders (results/E) or experiment names")
    p.add_argument("--out", help="where compare.md and compare.html go (default: results/compare/A-vs-B/)")
    args = p.parse_args(sys.argv[1:] if argv is None else argv)
    if len(args.studies) < 2:
        p.error("two studies or more to compare")
    try:
        compare(args.studies, args.out)
    except EegexpError as e:
        print(f"eegexp compare: error: {e}", file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    main()
