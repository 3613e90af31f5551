"""The parameters that differ between two presets, and how a value is shown in a diff."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from ..isp.params import (
    Params,
    iter_leaves,
)


@dataclass(frozen=True)
class Change:
    """One parameter that differs: dotted `path`, `old` value (in a) and `new` value (in b)."""

    path: str
    old: Any
    new: Any


def format_value(value: object) -> str:
    """A parameter value as a diff shows it: floats exactly (the shortest text that reads back
    as the same float, `.0` dropped), so two different values never print alike."""
    if isinstance(value, float) and math.isfinite(value):
        text = repr(value)
        return text[:-2] if text.endswith(".0") else text
    return str(value)


def diff_params(a: Params, b: Params) -> list[Change]:
    """The leaves whose values differ between `a` and `b`, in declaration order."""
    return [
        Change(path, old, new)
        for (path, old), (_, new) in zip(iter_leaves(a), iter_leaves(b), strict=True)
        if old != new or type(old) is not type(new)
    ]
