"""The parameters that differ between two presets, and how a value is shown in a diff."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from ..isp.params import (
    Params,
    iter_leaves,
)
from ..report import format_value


@dataclass(frozen=True)
class Change:
    """One parameter that differs: dotted `path`, `old` value (in a) and `new` value (in b)."""

    path: str
    old: Any
    new: Any


def diff_params(a: Params, b: Params) -> list[Change]:
    """The leaves whose values differ between `a` and `b`, in declaration order."""
    return [
        Change(path, old, new)
        for (path, old), (_, new) in zip(iter_leaves(a), iter_leaves(b), strict=True)
        if old != new or type(old) is not type(new)
    ]


def format_change(change: Change) -> str:
    """`path: old → new`, both values written exactly (`report.format_value`)."""
    return f"{change.path}: {format_value(change.old)} → {format_value(change.new)}"
