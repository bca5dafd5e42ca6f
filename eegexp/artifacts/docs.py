"""Render the artifact tables of ``docs/artifacts.md`` from the specs of :mod:`eegexp.artifacts`.

``python -m eegexp.artifacts.docs`` rewrites the generated part of docs/artifacts.md (everything
after the marker line); ``--check`` exits 1 where the file and the code disagree.
"""

from __future__ import annotations

import sys
from pathlib import Path

from . import annotations, calibration, capture, dataset, labels, localize, phantom, report, runs, tracking
from .spec import FileSpec

FAMILIES = (
    ("Capture sessions", capture), ("Calibration", calibration), ("Annotations", annotations),
    ("Labels", labels), ("The phantom model and the registrations", phantom), ("Dataset", dataset),
    ("Runs of the grid", runs), ("Report, predict, export", report), ("A subject's montage (localize)", localize),
    ("Experiment tracking", tracking),
)
MARKER = "<!-- generated from eegexp/artifacts/ by `python -m eegexp.artifacts.docs`; edit the code, not below -->"
DOC = Path(__file__).resolve().parents[2] / "docs" / "artifacts.md"


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def render_spec(spec: FileSpec) -> list[str]:
    lines = [f"### `{spec.path}`", "", spec.doc + (f" *(written by {spec.writer})*" if spec.writer else ""), ""]
    if spec.columns:
        lines += ["| column | type | unit | meaning |", "|---|---|---|---|"]
        lines += [f"| `{c.name}` | {c.dtype}{' or empty' if c.nullable else ''} | {c.unit} | {_cell(c.doc)} |"
                  for c in spec.columns]
        lines.append("")
        rules = []
        if spec.unique:
            rules.append(f"one per {', '.join(f'`{c}`' for c in spec.unique)}")
        if spec.increasing:
            rules.append(f"`{spec.increasing}` increasing down the table")
        if rules:
            lines += [f"Rows: {'; '.join(rules)}.", ""]
    if spec.keys:
        lines += ["| key | type | meaning |", "|---|---|---|"]
        lines += [f"| `{k.name}`{'' if k.required else ' (optional)'} | {_cell(k.type)} | {_cell(k.doc)} |"
                  for k in spec.keys]
        lines.append("")
    lines += [*spec.notes, ""] if spec.notes else []
    return lines


def render() -> str:
    lines = [MARKER, ""]
    for title, module in FAMILIES:
        lines += [f"## {title}", ""]
        for spec in module.SPECS:
            lines += render_spec(spec)
    return "\n".join(lines).rstrip() + "\n"


def split(text: str) -> tuple[str, str]:
    """The hand-written part of the document and its generated part."""
    if MARKER not in text:
        return text, ""
    head, tail = text.split(MARKER, 1)
    return head, MARKER + tail


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    head, generated = split(DOC.read_text())
    if "--check" in argv:
        if generated != render():
            print(f"{DOC}: the artifact tables differ from eegexp/artifacts/; run python -m eegexp.artifacts.docs",
                  file=sys.stderr)
            return 1
        return 0
    DOC.write_text(head.rstrip() + "\n\n" + render())
    print(f"wrote {DOC}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
