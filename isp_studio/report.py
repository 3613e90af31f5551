"""What isp-studio reports to a user: its exit codes, and how a value is written in a table,
a diff or a message."""

from __future__ import annotations

import math

__all__ = ["EXIT_BAD_INPUT", "EXIT_FAILED", "EXIT_OK", "format_value"]

#: Every command's exit codes.
EXIT_OK = 0
#: A regression expectation (or a goal of the command) failed, or a run of a sweep raised.
EXIT_FAILED = 1
#: Bad input: an unreadable or invalid preset, an unknown scenario, a bad or meaningless flag;
#: one line on stderr names the problem.
EXIT_BAD_INPUT = 2


def format_value(value: object, *, digits: int | None = None) -> str:
    """`value` as a user reads it.

    A finite float with `digits` significant digits (`{:.4g}` for digits=4), or exactly when
    `digits` is None: the shortest text that reads back as the same float, `.0` dropped, so two
    different values never print alike (diffs). `inf`, `-inf` and `nan` as such; a bool as YAML
    writes it (`true`, `false`); None (a metric that has no value) as `n/a`; anything else `str`.
    """
    if value is None:
        return "n/a"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float) and math.isfinite(value):
        if digits is not None:
            return f"{value:.{digits}g}"
        text = repr(value)
        return text[:-2] if text.endswith(".0") else text
    return str(value)
