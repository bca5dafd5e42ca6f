"""Validation of the JSON files of the contract with pydantic: each family declares a model of its
file, and :func:`read_model` reads and checks it, turning the first problem into one
:class:`ArtifactError` line naming the file, the key (``depth.dist``, ``electrodes[3].x``) and the value."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, TypeVar

import numpy as np
from pydantic import AfterValidator, BaseModel, ConfigDict, ValidationError

from ..core import geometry as geo
from ..core.errors import ArtifactError, GeometryError
from ..core.io import read_json

M = TypeVar("M", bound=BaseModel)


class Strict(BaseModel):
    """A model of a JSON mapping: numbers stay numbers (no "12" for 12), extra keys are kept."""

    model_config = ConfigDict(strict=True, extra="allow")


def _finite(x: float) -> float:
    if not math.isfinite(x):
        raise ValueError("not a finite number")
    return x


def _rigid(T: list[list[float]]) -> list[list[float]]:
    try:
        geo.check_transform(np.asarray(T, dtype=float), "transform")
    except GeometryError as e:
        raise ValueError(str(e).removeprefix("transform: ")) from None
    return T


Finite = Annotated[float, AfterValidator(_finite)]
Positive = Annotated[float, AfterValidator(lambda x: _positive(_finite(x)))]


def _positive(x: float) -> float:
    if x <= 0:
        raise ValueError("must be positive")
    return x

Rigid = Annotated[list[Annotated[list[Finite], AfterValidator(lambda r: _len(r, 4))]],
                  AfterValidator(lambda T: _rigid(_len(T, 4)))]


def _len(v: list, n: int) -> list:
    if len(v) != n:
        raise ValueError(f"{n} values expected, got {len(v)}")
    return v


def fixed(n: int):
    """A list of exactly ``n`` finite numbers."""
    return Annotated[list[Finite], AfterValidator(lambda v: _len(v, n))]


def _where(loc: tuple) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def validate_json(data, model: type[M], path: str | Path) -> M:
    """``data`` (a parsed JSON mapping) as ``model``, or one ArtifactError line naming the key and value."""
    try:
        return model.model_validate(data)
    except ValidationError as e:
        err = e.errors()[0]
        where = _where(err["loc"])
        if not where:  # a rule across keys
            raise ArtifactError(f"{path}: {err['msg'].removeprefix('Value error, ')}") from None
        if err["type"] == "missing":
            raise ArtifactError(f"{path}: key {where} is missing") from None
        value = err.get("input")
        shown = repr(value) if not isinstance(value, (dict, list)) or len(repr(value)) < 60 else type(value).__name__
        raise ArtifactError(f"{path}: key {where} = {shown}: {err['msg'].removeprefix('Value error, ')}") from None


def read_model(path: str | Path, model: type[M]) -> M:
    """A JSON artifact read and checked against ``model``."""
    return validate_json(read_json(path), model, path)
