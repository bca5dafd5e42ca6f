"""The start-up and exit workarounds of the stage apps and of Snakemake, together, each worth a
measured part of every job (docs/benchmarks.md, "Start-up and exit"). Each one changes only how fast
a process starts or ends, never what it computes; without any of them the results are the same.

- :func:`compose_once`: Hydra's app start composes the config tree twice, once only to read
  ``hydra.mode``; where nothing can set it, that first composition is skipped.
- :func:`freeze_at_exit`: Python's exit collects cyclic garbage over every object the imports made
  (torch, timm, pandas); frozen, they are left to the operating system.
- :func:`stop_rate_timers`: Snakemake's scheduler leaves a non-daemon 1 s ``threading.Timer`` (its job
  rate limit), for which Python's exit waits.
"""

from __future__ import annotations

import gc
import re
import threading
from pathlib import Path

_HYDRA_MODE_KEY = re.compile(r"^[+~]*hydra\.(mode|searchpath)\b")
_PACKAGE = re.compile(r"(?m)^#\s*@package\s+(\S+)")


def may_set_hydra_mode(argv: list[str], conf: Path) -> bool:
    """Whether a command line or a file of the config tree ``conf`` might set Hydra's ``hydra.mode``
    (or its search path, which might bring a file that does): an override of it, or a file that
    holds it at its package (``@package`` header, else its folder: ``hydra/`` is Hydra's, the
    primary config and ``_global_`` hold a ``hydra:`` block). eegexp's tree sets it nowhere: the
    mode is -m/--multirun's."""
    import yaml

    if any(_HYDRA_MODE_KEY.match(a) for a in argv):
        return True
    loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
    for f in sorted(conf.rglob("*.yaml")):
        text = f.read_text()
        if "mode" not in text and "searchpath" not in text:
            continue
        header = _PACKAGE.search(text)
        folder = ".".join(f.parent.relative_to(conf).parts)  # the default package: the file's group
        package = folder if not header or header[1] == "_group_" else header[1].removeprefix("_global_").lstrip(".")
        if package not in ("", "hydra"):
            continue  # another package (hydra.launcher, model, ...): no hydra.mode there
        node = yaml.load(text, Loader=loader)
        if package == "" and isinstance(node, dict):
            node = node.get("hydra")
        if isinstance(node, dict) and ({"mode", "searchpath"} & node.keys()):
            return True
    return False


def compose_once(argv: list[str], conf: Path) -> None:
    """Make Hydra's app start compose the config once, not twice. Before the composition for the run,
    Hydra composes the whole tree once more only to read ``hydra.mode`` (``Hydra.get_mode``). Where
    nothing can set it (:func:`may_set_hydra_mode`), that composition's answer is None, its default,
    and Hydra takes the mode from -m/--multirun: the answer is given without composing. Where
    something might set it, or a Hydra without that step runs, Hydra composes as always."""
    from hydra._internal.hydra import Hydra

    if callable(getattr(Hydra, "get_mode", None)) and not may_set_hydra_mode(argv, conf):
        Hydra.get_mode = lambda self, config_name, overrides: None


def freeze_at_exit() -> None:
    """Move every object this process holds now to the collector's permanent generation
    (``gc.freeze``): the collection at Python's exit passes over them no more. Cyclic garbage among
    them is left to the OS; atexit handlers, logging's flush and ``weakref.finalize`` still run."""
    gc.freeze()


def stop_rate_timers() -> None:
    """Cancel the pending non-daemon ``threading.Timer``\\ s of this process (the Snakefile's
    onsuccess/onerror, when Snakemake's scheduler is done)."""
    for t in threading.enumerate():
        if isinstance(t, threading.Timer) and not t.daemon:
            t.cancel()
