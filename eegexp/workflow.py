"""What the Snakemake workflow computes from the code and the config, apart from the stage registry
(:mod:`eegexp.stages`): each stage's code closure, each job's config digest, and the cache that keeps
both (and the composed tree) across Snakemake starts.

A job reruns exactly when what it reads changes: its input files (Snakemake's own check), the config
it reads (:data:`eegexp.stages.reads.READS`, hashed after resolution, so spelling does not matter) and the
source files it runs (the import closure of its stage app, less the config's checks: :data:`CONFIG_CHECKS`).
``workflow/rules/common.smk`` turns these into each rule's params.
"""

from __future__ import annotations

import ast
import fcntl
import functools
import hashlib
import importlib.util
import json
import os
from collections.abc import Callable, Iterable
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

PACKAGE_DIR = Path(__file__).resolve().parent


def _module_file(module: str) -> Path | None:
    """The source file of an ``eegexp.*`` module (a package's ``__init__.py``), None if there is none."""
    parts = module.split(".")[1:]
    if not parts:
        return PACKAGE_DIR / "__init__.py"
    rel = Path(*parts)
    for p in (PACKAGE_DIR / rel.with_suffix(".py"), PACKAGE_DIR / rel / "__init__.py"):
        if p.is_file():
            return p
    return None


def _imports(module: str, path: Path, at_load: bool = False) -> set[str]:
    """The ``eegexp.*`` and ``torch.*`` modules a source file imports (at any depth in the file; ``at_load``:
    among its own statements, :func:`_load_statements`). Each file is parsed once per process and version
    of it (the workflow asks for every stage's closure at start)."""
    st = path.stat()
    return set(_imports_of(module, str(path), st.st_mtime_ns, st.st_size, at_load))


def _load_statements(tree: ast.Module):
    """The statements a module runs when it is imported: its own, and those in an ``if``, ``try`` or
    ``with`` among them; not a function's, which run only when it is called."""
    todo = list(tree.body)
    while todo:
        node = todo.pop()
        yield node
        if isinstance(node, (ast.If, ast.Try, ast.With)):
            todo += [*node.body, *getattr(node, "orelse", []), *getattr(node, "finalbody", []),
                     *(n for h in getattr(node, "handlers", []) for n in h.body)]


@functools.cache
def _imports_of(module: str, path_: str, mtime_ns: int, size: int, at_load: bool = False) -> frozenset[str]:
    path = Path(path_)
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = set()
    tree = ast.parse(path.read_text(), str(path))
    for node in _load_statements(tree) if at_load else ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.split(".")[0] in ("eegexp", "torch"))
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(parts + ([base] if base else []))
            if base.split(".")[0] == "torch":
                found.add(base)
            if base.split(".")[0] != "eegexp":
                continue
            found.add(base)
            found.update(f"{base}.{a.name}" for a in node.names)  # `from pkg import submodule`
    return frozenset(found)


def _closure(modules: Iterable[str], skip: Iterable[str], at_load: bool) -> dict[str, Path]:
    """Each module of the import closure inside eegexp (parent packages included) and its source file."""
    seen: dict[str, Path] = {}
    todo, skip = list(modules), set(skip)
    while todo:
        m = todo.pop()
        if m in seen or m in skip:
            continue
        parts = m.split(".")
        todo += [".".join(parts[:i]) for i in range(1, len(parts))]  # importing a.b.c runs a and a.b
        path = _module_file(m)
        if path is None:
            continue  # a name imported from a module, not a module itself
        seen[m] = path
        todo += sorted(x for x in _imports(m, path, at_load) - seen.keys() if x.split(".")[0] == "eegexp")
    return seen


def code_closure(*modules: str, skip: Iterable[str] = (), at_load: bool = False) -> list[Path]:
    """The source files the modules run: their import closure inside eegexp, parent packages included.
    A change to any of them can change what the modules compute. The modules of ``skip`` are left out,
    and so is what only they import. ``at_load``: only what importing the modules imports (no function's
    own imports)."""
    return sorted(set(_closure(modules, skip, at_load).values()))


def imports_torch(module: str) -> bool:
    """Whether importing ``module`` (an ``eegexp.*`` module: a stage's app) imports torch, read from the
    source (its closure at load): a training's app does, the report's does not (it reads runs/ files
    without torch, importing it only in a function it does not call). A prefork server whose jobs' stage
    apps import torch imports it first."""
    return any(x.split(".")[0] == "torch" for m, path in _closure([module], (), True).items()
               for x in _imports(m, path, at_load=True))


# What a job runs only to check its config: the schema's types, ranges and choices and the cross-key
# rules. They decide whether a job starts, never what it computes; the values they let through are what
# the job reads, and its config digest hashes those (a default, a type: the composed value changes).
# So an edit there (a new key, a new choice) reruns no job; an edit to the values does, by the digest.
CONFIG_CHECKS = ("eegexp.config.schema", "eegexp.config.validation")


def stage_closure(module: str) -> list[Path]:
    """The source files a stage's job runs: ``python -m eegexp <stage>`` (the CLI) and the stage app,
    without the config's checks (:data:`CONFIG_CHECKS`)."""
    return code_closure("eegexp.__main__", f"eegexp.stages.{module}", skip=CONFIG_CHECKS)


def _pruned(value):
    """``value`` without its null mapping entries: a null key means what its absence means, so a new key
    whose default is null leaves every digest as it was and no study reruns for it."""
    if isinstance(value, dict):
        return {k: _pruned(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [_pruned(v) for v in value]
    return value


def _in_study(value, roots: tuple[str, ...]):
    """``value`` with every path inside the study's folder (``roots``: as the config spells it, and
    absolute) written relative to it: a study made again in another results folder (a lab's second
    checkout) hashes alike."""
    if isinstance(value, dict):
        return {k: _in_study(v, roots) for k, v in value.items()}
    if isinstance(value, list):
        return [_in_study(v, roots) for v in value]
    if isinstance(value, str):
        for root in roots:
            if value == root or value.startswith(root + "/"):
                return "<study>" + value[len(root):]
    return value


def config_digest(cfg: DictConfig, keys: Iterable[str], **fmt: str) -> str:
    """A hash of the resolved values of config ``keys`` (``{session}`` etc. filled from ``fmt``): equal
    for every spelling of one config (defaults spelled out, overrides reordered) and in every results
    folder (:func:`_in_study`), different when a value a stage uses changes. A null counts as the key's
    absence (:func:`_pruned`)."""
    parts = {}
    for k in keys:
        key = k.format(**fmt)
        node = OmegaConf.select(cfg, key, throw_on_missing=True)
        parts[key] = OmegaConf.to_container(node, resolve=True) if OmegaConf.is_config(node) else node
    roots = (str(cfg.paths.root).rstrip("/"), os.path.abspath(str(cfg.paths.root)))
    return hashlib.sha256(json.dumps(_in_study(_pruned(parts), roots), sort_keys=True, default=str).encode()).hexdigest()[:16]


def _key(paths: Iterable[Path], *texts: str) -> str:
    h = hashlib.sha256()
    for t in texts:
        h.update(t.encode())
    for p in paths:
        h.update(p.as_posix().encode())
        h.update(p.read_bytes())
    return h.hexdigest()


RESULTS_OVERRIDE = "paths.results="  # the results folder, in which no job's digest differs


class WorkflowCache:
    """What every start of Snakemake computes from the config tree and the code, kept on disk.

    Composing the config (0.6 s), each job's config digest (0.3 s each, a dozen in a grid) and each
    stage's code closure (0.4 s for all) would otherwise cost every ``snakemake`` call, a dry run or a
    report rebuild, a second and more. Each entry is keyed by everything it is computed from: the
    composed config by the overrides, every file of conf/, the config code, the registry and Hydra's
    version; the digests by the same but for the results folder (``paths.results``), in which no digest
    differs; the closures by the content of every eegexp source file. A change
    to any of those recomputes them; a failed composition is never kept, so a bad override fails as
    before. With the cache current Hydra is never imported (``compose`` imports it on a miss).
    One file an entry, so that two Snakemake starts of different configs at once (two test workers,
    two experiments) never write over each other's entries; the newest ``keep`` files are kept.
    """

    def __init__(self, base: Path, overrides: list[str], folder: Path, keep: int = 30):
        self.base, self.overrides, self.folder, self.keep = Path(base), list(overrides), Path(folder), keep
        package = self.base / "eegexp"
        tree_files = [*sorted((self.base / "conf").rglob("*.yaml")), *sorted((package / "config").glob("*.py")),
                      package / "artifacts" / "layout.py", package / "stages" / "__init__.py",
                      Path(importlib.util.find_spec("hydra").origin)]  # Hydra's __init__, its __version__ (found, not imported)
        self.tree_key = _key(tree_files, json.dumps(self.overrides))
        # a job's digest is the same in every results folder (config_digest), so the digests are kept
        # apart from the folder's own tree, for every folder of the same config (a test's, a second disk)
        in_any_folder = [o for o in self.overrides if not o.startswith(RESULTS_OVERRIDE)]
        self.digests_key = f"digests-{_key(tree_files, json.dumps(in_any_folder))}"
        self.code_key = f"code-{_key(sorted(package.rglob('*.py')))}"
        self._tree, self._digests, self._code = (self._load(k) for k in (self.tree_key, self.digests_key, self.code_key))
        self._composed: dict[tuple[str, ...], DictConfig] = {}

    def _load(self, key: str) -> dict:
        try:
            return json.loads((self.folder / f"{key}.json").read_text())
        except (OSError, ValueError):
            return {}

    def _save(self) -> None:
        """Write the entries, each merged with what another start wrote to it meanwhile (every value is
        a function of its key: two starts of one config in two folders, or of two sets of targets, add
        different jobs' digests to one entry), under a lock, so that no start drops another's."""
        self.folder.mkdir(parents=True, exist_ok=True)
        with open(self.folder / ".lock", "a") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            for key, entry in ((self.tree_key, self._tree), (self.digests_key, self._digests), (self.code_key, self._code)):
                for k, v in self._load(key).items():
                    entry.setdefault(k, v)
                tmp = self.folder / f"{key}.{os.getpid()}.tmp"
                tmp.write_text(json.dumps(entry))
                os.replace(tmp, self.folder / f"{key}.json")
            for old in sorted(self.folder.glob("*.json"), key=lambda f: f.stat().st_mtime)[:-self.keep]:
                old.unlink(missing_ok=True)

    def compose(self, extra: tuple[str, ...] = ()) -> DictConfig:
        """The config tree composed by Hydra with the overrides and ``extra`` (validated), from ``base/conf``:
        one Hydra composition for each choice of config groups, the values among ``extra`` (a job's session,
        split, adaptation) set on it (:func:`~eegexp.config.composition.compose`; a cold dry run of
        ``experiment=adapt_shifts``: 93 compositions to 3)."""
        if extra not in self._composed:
            from .config import composition  # Hydra's import, only where the cache has no entry

            self._composed[extra] = composition.compose([*self.overrides, *extra], config_dir=self.base / "conf")
        return self._composed[extra]

    def config(self) -> DictConfig:
        """The composed tree of the overrides (unresolved), from the cache where it is current."""
        if "config" not in self._tree:
            self._tree["config"] = OmegaConf.to_container(self.compose(), resolve=False)  # a bad override stops here
            self._save()
        return OmegaConf.create(self._tree["config"])

    def digest(self, stage: str, reads: Iterable[str], extra: tuple[str, ...], wildcards: dict[str, str]) -> str:
        """:func:`config_digest` of a job of ``stage``: the tree composed with the job's ``extra`` overrides."""
        key = json.dumps([stage, list(extra), sorted(wildcards.items())])
        if key not in self._digests:
            self._digests[key] = config_digest(self.compose(extra), reads, **wildcards)
            self._save()
        return self._digests[key]

    def code(self, stage: str, closure: Callable[[], list[Path]]) -> list[str]:
        """The source files of ``stage`` (``closure()``, from the cache where it is current)."""
        if stage not in self._code:
            self._code[stage] = [str(p) for p in closure()]
            self._save()
        return self._code[stage]

    def imports_torch(self, module: str) -> bool:
        """:func:`imports_torch` of ``module``, from the cache where it is current."""
        key = f"{module}: imports torch"
        if key not in self._code:
            self._code[key] = imports_torch(module)
            self._save()
        return self._code[key]

