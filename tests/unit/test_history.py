"""The product (its tests too) cites no issue, session or commit; CHANGELOG.md may: scripts/check_history.py holds on the checkout and
refuses each kind of citation, naming the file and line."""

import subprocess
import sys

import pytest

from tests.helpers import ROOT

CHECK = [sys.executable, str(ROOT / "scripts" / "check_history.py")]


def test_the_product_cites_no_history():
    r = subprocess.run(CHECK, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout[-3000:]


def _repo(tmp_path, text):
    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "a.md").write_text(text)
    (tmp_path / "CHANGELOG.md").write_text("# history belongs here: issue 3, session 4\n")
    return tmp_path


@pytest.mark.parametrize("line, what", [
    ("The labels (issue 16) are better.", "an issue number"),
    ("Measured in session 10 on the EPYC.", "a session number"),
    ("as #17 asked", "an issue reference"),
    ("the rebuild at c5694b1 was faster", "a commit hash"),
])
def test_each_kind_of_citation_is_refused(tmp_path, line, what):
    root = _repo(tmp_path, f"# Notes\n\nfine text, colour #333; and a digest 6bb217c3238fde3d\n{line}\n")
    r = subprocess.run([*CHECK, str(root)], capture_output=True, text=True)
    assert r.returncode == 1
    lines = r.stdout.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"docs/a.md:4: {what} ("), r.stdout
