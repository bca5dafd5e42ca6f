"""The vocabulary of the artifact contract: a table's columns, a JSON file's keys, a file's role.

Each artifact module declares its files with these specs once; the readers and writers use
their column and key lists, and ``docs/artifacts.md`` is rendered from them
(:mod:`eegexp.artifacts.docs`), so the code and the document cannot drift apart.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from ..core.data import POSE_NAMES
from ..core.errors import ArtifactError


@dataclass(frozen=True)
class Column:
    """One column of a table: its name, type (int, float, bool, str), unit (``""``: none) and meaning.
    Values are required and finite unless ``nullable`` (then empty / NaN is allowed)."""

    name: str
    dtype: str
    unit: str
    doc: str
    nullable: bool = False


@dataclass(frozen=True)
class Key:
    """One top-level key of a JSON (or ``torch.save``) mapping."""

    name: str
    type: str
    doc: str
    required: bool = True


@dataclass(frozen=True)
class FileSpec:
    """A file of the contract: where it lives (relative to the experiment root ``results/E``),
    what it holds, and its columns or keys."""

    path: str
    doc: str
    columns: tuple[Column, ...] = ()
    keys: tuple[Key, ...] = ()
    writer: str = ""  # the stage that writes it
    notes: tuple[str, ...] = field(default_factory=tuple)
    unique: tuple[str, ...] = ()  # columns that identify a row (no two rows share them)
    increasing: str | None = None  # a column whose values strictly increase down the table

    def subset(self, columns: list[str]) -> FileSpec:
        """The spec with only ``columns`` (a reader that needs fewer), its row checks where they apply."""
        cols = tuple(c for c in self.columns if c.name in columns)
        missing = sorted(set(columns) - {c.name for c in cols})
        if missing:
            raise KeyError(f"{self.path}: no column(s) {missing}")
        keep = {c.name for c in cols}
        return replace(self, columns=cols, unique=self.unique if set(self.unique) <= keep else (),
                       increasing=self.increasing if self.increasing in keep else None)

    @property
    def column_names(self) -> list[str]:
        return [c.name for c in self.columns]

    @property
    def key_names(self) -> list[str]:
        return [k.name for k in self.keys]

    @property
    def required_keys(self) -> list[str]:
        return [k.name for k in self.keys if k.required]

    def require_keys(self, mapping: dict, path, what: str) -> None:
        """A writer's check: ``mapping`` has every required key, else one ArtifactError naming them."""
        missing = [k for k in self.required_keys if k not in mapping]
        if missing:
            raise ArtifactError(f"{path}: {what} lacks {missing}")


def pose_columns(prefix: str = "", frame: str = "R", of: str = "EF") -> tuple[Column, ...]:
    """The six columns of a pose ``T_{frame}_{of}`` on disk (:data:`eegexp.core.data.POSE_NAMES`): position
    (mm) and rotation vector (rad)."""
    what = f"T_{frame}_{of}"
    return tuple(Column(f"{prefix}{name}", "float", "rad" if name.startswith("r") else "mm",
                        f"{what}: {'rotation vector' if name.startswith('r') else 'position'} {name[-1]}")
                 for name in POSE_NAMES)
