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
    ("labels/transfer.py", "import hydra  # noqa", {"Libraries import no stage app, CLI, workflow machinery, config package or Hydra",
                                                     "Algorithms open no file and take no DictConfig"}),
    # a stage writing a file around the artifact writers
    ("stages/labels.py", "from ..core.io import write_csv  # noqa",
     {"Only artifacts/, formats/ and learn.onnx use eegexp.core.io"}),
])
def test_a_violation_breaks_its_contract(copy, module, line, expect):
    inject(copy, module, line)
    rc, out, broken = lint(copy)
    assert rc != 0
    assert broken == expect, out[-3000:]


FILE_CALLS = {"open", "read_text", "read_bytes", "write_text", "write_bytes", "load", "save", "savez", "imread",
              "imwrite", "read_csv", "read_parquet", "to_csv", "to_parquet", "read_point_cloud", "write_point_cloud",
              "mkdir", "unlink", "rename", "replace", "savefig"}


def algorithm_modules() -> list[str]:
    import tomllib

    contracts = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]["contracts"]
    return next(c for c in contracts if c["name"] == "Algorithms open no file and take no DictConfig")["source_modules"]


def file_calls(path) -> list[str]:
    """The calls in a source file whose name is one of the file-opening ones (``open(...)``, ``x.read_text()``,
    ``np.load(...)``, ...), as ``line: name``; a string's ``.replace`` is told apart by its receiver."""
    import ast

    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Call):
            f = node.func
            name = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else None
            if name == "replace" and isinstance(f, ast.Attribute) and not (isinstance(f.value, ast.Name) and f.value.id == "os"):
                continue  # str.replace, dataclasses.replace: not os.replace
            if name in FILE_CALLS and not (name in ("load", "save") and isinstance(f, ast.Attribute)
                                           and isinstance(f.value, ast.Name) and f.value.id in ("json", "pickle")):
                found.append(f"{node.lineno}: {name}")
            elif name in ("load", "save") and isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name) \
                    and f.value.id in ("json", "pickle"):
                found.append(f"{node.lineno}: {f.value.id}.{name}")
    return found


def test_the_algorithms_open_no_file():
    """Beside the contract on imports: no algorithm module calls what opens, writes or deletes a file
    (the stage apps read through eegexp.artifacts and hand the algorithms data)."""
    modules = algorithm_modules()
    assert "eegexp.labels.transfer" in modules and "eegexp.labels.registration" in modules
    for m in modules:
        path = ROOT / (m.replace(".", "/") + ".py")
        assert path.is_file(), m
        assert file_calls(path) == [], (m, file_calls(path))


def test_a_file_call_is_found(tmp_path):
    p = tmp_path / "m.py"
    p.write_text("import numpy as np\nfrom pathlib import Path\n\ndef f(x):\n    y = x.replace('a', 'b')\n"
                 "    return np.load(Path('a.npy')), Path('b').read_text(), open('c')\n")
    assert file_calls(p) == ["6: load", "6: read_text", "6: open"]
