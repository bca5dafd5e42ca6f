"""The layering of the package, enforced by import-linter's contracts (pyproject.toml): they hold on
the code as it is, and each kind of violation breaks the contract meant to catch it."""

import re
import shutil
import subprocess
import sys

import pytest

from tests.helpers import ROOT

LINT = [sys.executable, "-c", "import sys; from importlinter.cli import lint_imports_command; "
        "sys.exit(lint_imports_command())", "--no-cache"]


def lint(cwd):
    r = subprocess.run(LINT, cwd=cwd, capture_output=True, text=True, env={"PYTHONPATH": str(cwd), "PATH": ""})
    broken = set(re.findall(r"^(.+?) BROKEN$", r.stdout, flags=re.M))
    return r.returncode, r.stdout, broken


def test_the_contracts_hold():
    rc, out, broken = lint(ROOT)
    assert rc == 0 and not broken, out[-3000:]
    assert "Contracts: 6 kept, 0 broken." in out


@pytest.fixture
def copy(tmp_path):
    shutil.copytree(ROOT / "eegexp", tmp_path / "eegexp", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    return tmp_path


def inject(copy, module, line):
    """Add ``line`` (an import, at module level or in a function) to the end of a module of the copy."""
    path = copy / "eegexp" / module
    path.write_text(path.read_text() + "\n\n" + line + "\n")


@pytest.mark.parametrize("module, line, expect", [
    # the rig reaching up to a stage app, inside a function: a library importing a stage, the rig
    # importing (through the stage) what drives it, a cycle (stages -> acquisition -> rig -> stages), and through the rig every
    # stage that uses it reaching the capture stage
    ("capture/rig/ur.py", "def _hack():\n    import eegexp.stages.capture  # noqa", {
        "Libraries import no stage app, CLI, workflow machinery, config package or Hydra",
        "No stage app imports another stage app", "No import cycles in eegexp, at any depth",
        "The rig and the simulator import nothing that drives them"}),
    # one stage app using another's code
    ("stages/report.py", "from .evaluate import evaluate  # noqa", {"No stage app imports another stage app"}),
    # a cycle between two libraries, hidden in a function
    ("core/camera.py", "def _hack():\n    from ..artifacts import capture  # noqa",
     {"No import cycles in eegexp, at any depth", "Algorithms open no file and take no DictConfig"}),
    # an algorithm reading its own inputs instead of being given them
    ("calibration/board.py", "def _hack():\n    from ..artifacts.capture import read_frames  # noqa",
     {"Algorithms open no file and take no DictConfig"}),
    # a library that knows Hydra
    ("labels/transfer.py", "import hydra  # noqa", {"Libraries import no stage app, CLI, workflow machinery, config package or Hydra"}),
    # a stage writing a file around the artifact writers
    ("stages/labels.py", "from ..core.io import write_csv  # noqa",
     {"Only artifacts/, formats/ and learn.onnx use eegexp.core.io"}),
])
def test_a_violation_breaks_its_contract(copy, module, line, expect):
    inject(copy, module, line)
    rc, out, broken = lint(copy)
    assert rc != 0
    assert broken == expect, out[-3000:]
