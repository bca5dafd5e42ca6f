"""Refuse development history in the product: a file of the package, its config, workflow, docs,
benches, scripts or tests that cites an issue or session number or a commit hash. History goes to
CHANGELOG.md; a comment or a doc says what a thing is and why.

    python scripts/check_history.py [ROOT]     # exit 1 with one line per finding
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

# what a product file may not say: "issue 16", "issues 16-18", "session 10", "(#17)", a commit hash
PATTERNS = {
    "an issue number": re.compile(r"\b[Ii]ssues? ?#?\d+"),
    "a session number": re.compile(r"\b[Ss]essions? \d+\b"),
    "an issue reference": re.compile(r"(?<![\w&\"':])#\d{1,4}\b(?![;}\w])"),  # not a colour (#333;, "#888")
    "a commit hash": re.compile(r"(?<![#\w])(?=[0-9a-f]*[a-f])(?=[0-9a-f]*\d)[0-9a-f]{7,10}\b"),
}
PRODUCT = ("README.md", "Snakefile", "Makefile", "pyproject.toml", "docs", "eegexp", "conf", "workflow", "bench", "scripts",
           "tests")
OWN = ("scripts/check_history.py", "tests/unit/test_history.py")  # this check and its test: they spell the patterns out
SKIP_SUFFIXES = {".png", ".jpg", ".svg", ".npz", ".parquet", ".pt", ".onnx"}


def product_files(root: Path) -> list[Path]:
    """The tracked and untracked (not ignored) files under the product paths."""
    out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard", "--", *PRODUCT],
                         cwd=root, capture_output=True, text=True, check=True).stdout
    return [root / f for f in out.splitlines() if (root / f).is_file() and Path(f).suffix not in SKIP_SUFFIXES]


def findings(root: Path) -> list[str]:
    found = []
    for path in product_files(root):
        if path.relative_to(root).as_posix() in OWN:
            continue
        try:
            lines = path.read_text().splitlines()
        except UnicodeDecodeError:
            continue
        for i, line in enumerate(lines, 1):
            for what, pattern in PATTERNS.items():
                m = pattern.search(line)
                if m:
                    found.append(f"{path.relative_to(root)}:{i}: {what} ({m[0]!r}); say what and why, history goes to CHANGELOG.md")
    return found


def main(argv: list[str]) -> int:
    root = Path(argv[0] if argv else Path(__file__).resolve().parent.parent)
    found = findings(root)
    for f in found:
        print(f)
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
