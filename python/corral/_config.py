"""Reading config tables into dataclasses."""

from __future__ import annotations

from dataclasses import fields
from typing import Any, Mapping, TypeVar

T = TypeVar("T")


def check_keys(cls: type, values: Mapping[str, Any], where: str) -> None:
    """A ``ValueError`` naming ``where`` (e.g. ``"[selfplay]"``), the keys of ``values`` that
    are not fields of the dataclass ``cls``, and the known keys."""
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ValueError(f"{where}: unknown keys {unknown}; known: {sorted(known)}")


def from_mapping(cls: type[T], values: Mapping[str, Any], where: str) -> T:
    """``cls(**values)`` after :func:`check_keys`."""
    check_keys(cls, values, where)
    return cls(**dict(values))
