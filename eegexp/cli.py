"""``eegexp <stage> [key=value ...]``: runs a stage's Hydra app (also ``python -m eegexp <stage>``)."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

from .artifacts.layout import Layout
from .stages import STAGES

USAGE = (
    "usage: eegexp <stage> [key=value ...]\n       eegexp annotate-ui <capture session folder> [key=value ...]\n"
    "       eegexp compare <study> <study> [...] [--out DIR]   studies side by side: config and metrics\n"
    "       eegexp status <study> [--watch S]                  where a study stands, from its files\n\nstages:\n"
    + "\n".join(f"  {k:<14} {v.help}" for k, v in STAGES.items())
    + "\n\nHydra options work as usual, e.g. `eegexp capture --cfg job` prints the composed config.\n"
)


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        sys.stdout.write(USAGE)
        return
    stage, rest = argv[0], argv[1:]
    if stage in ("compare", "status"):  # tools over studies' files, not Hydra apps
        importlib.import_module(f"eegexp.stages.{stage}").main(rest)
        return
    if stage not in STAGES:
        sys.stderr.write(f"eegexp: error: unknown stage {stage!r} (known: {', '.join(STAGES)})\n")
        sys.exit(2)
    if stage == "annotate-ui" and rest and "=" not in rest[0] and not rest[0].startswith("-"):
        # eegexp annotate-ui results/E/capture/test: that session, into results/E/annotations
        session = Path(rest[0])
        out = Layout(session.resolve().parent.parent).annotations.path
        rest = [f"annotate_ui.capture_dir={session}", f"out_dir={out}", *rest[1:]]
    module = importlib.import_module(f"eegexp.stages.{STAGES[stage].module}")
    sys.argv = [f"eegexp {stage}", *rest]
    module.main()


if __name__ == "__main__":
    main()
