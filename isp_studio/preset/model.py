"""The data model of a preset: `Preset`, its regression entries and expectations, names,
and `PresetError`."""

from __future__ import annotations

import dataclasses
import math
import re
import types
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

from ..isp.params import (
    Params,
)
from ..report import format_value

#: The schema version this module reads and writes.
SCHEMA_VERSION = 1

#: Preset names (and so the stems of preset files): no slash, dot, space or NUL can get through.
NAME_PATTERN = r"[A-Za-z0-9_-]{1,64}"

NAME_RE = re.compile(NAME_PATTERN)

#: A preset is a few kB; anything much larger is not a preset (and is not parsed).
MAX_PRESET_BYTES = 256 * 1024

#: Metrics a regression entry may expect, and their kind. Each is a key of
#: `runtime.METRIC_KEYS` (a test checks it); the identity keys (scenario, preset, seed, agents)
#: are left out because they describe the run rather than measure it.
EXPECTABLE_METRICS: Mapping[str, type] = types.MappingProxyType(
    {
        "collisions": int,
        "reached_goal": bool,
        "time_to_goal_s": float,
        "min_ttc_s": float,
        "min_clearance_m": float,
        "path_length_m": float,
        "frames": int,
        "sim_time_s": float,
        "wall_time_s": float,
        "pipeline_ms_median": float,
        "pipeline_ms_p95": float,
        "tau_rel_error_median": float,
        "tau_rel_error_p90": float,
        "stopped_short": bool,
    }
)


class PresetError(ValueError):
    """A preset (file, upload or ROS import) is unreadable or invalid.

    `str(err)` is one line: `<source>: <key path>: <rule>` (the key path is left out when the
    problem is the whole file). The parts are kept as `source`, `key` and `rule`.
    """

    def __init__(self, source: str, rule: str, key: str | None = None) -> None:
        self.source = one_line(source)
        self.key = None if key is None else one_line(key)
        self.rule = one_line(rule)
        where = f"{self.source}: {self.key}: " if self.key else f"{self.source}: "
        super().__init__(where + self.rule)


#: What `str.splitlines` breaks a line at, besides \r and \n.
_OTHER_LINE_BREAKS_IN_MESSAGES = re.compile("[\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029]")


def one_line(text: str) -> str:
    """`text` as one line UTF-8 can encode: line breaks escaped (`\\n`, `\\u2028`), and so are
    surrogates (`\\udcff`: a file name's undecodable byte, a key's lone `\\ud800` escape)."""
    text = text.replace("\r", "\\r").replace("\n", "\\n")
    text = _OTHER_LINE_BREAKS_IN_MESSAGES.sub(
        lambda m: m[0].encode("unicode_escape").decode("ascii"), text
    )
    return text.encode("utf-8", "backslashreplace").decode("utf-8")


# ----------------------------------------------------------------------------------------------
# Regression entries


COMPARISON_RE = re.compile(
    r"\s*(>=|<=|==|>|<)\s*([-+]?(?:inf|(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?))\s*"
)

Comparison = Literal["==", ">=", "<=", ">", "<"]


@dataclass(frozen=True)
class Expectation:
    """What a regression entry expects of one metric.

    In a file, a number or a bool means equality (`collisions: 0`, `reached_goal: true`); a
    string is a comparison with a number: `">=1.0"`, `"<= 30"`, `"<5"`, `">0"`, `"==inf"`.

    `check(value)` compares as floats, so an infinite metric satisfies a bound that infinity
    satisfies: `min_ttc_s: ">=1.0"` passes when nothing ever approached (τ = +inf), and
    `time_to_goal_s: "<=30"` fails when the goal was never reached (+inf). A missing (None) or
    NaN value fails every expectation.
    """

    op: Comparison
    bound: float | int | bool

    def check(self, value: Any) -> bool:
        """Whether `value` (a metric of a run) meets this expectation."""
        if value is None:
            return False
        if isinstance(self.bound, bool):
            return isinstance(value, bool | int) and bool(value) is self.bound
        try:
            number = float(value)
        except (TypeError, ValueError):
            return False
        if math.isnan(number):
            return False
        bound = float(self.bound)
        return {
            "==": number == bound,
            ">=": number >= bound,
            "<=": number <= bound,
            ">": number > bound,
            "<": number < bound,
        }[self.op]

    def to_yaml(self) -> bool | int | float | str:
        """The value as written in a preset file (equality as a bare value)."""
        if self.op == "==" and math.isfinite(float(self.bound)):
            return self.bound
        return f"{self.op}{format_value(float(self.bound))}"

    def __str__(self) -> str:
        value = self.to_yaml()
        if isinstance(value, bool):
            return "true" if value else "false"
        return str(value)


@dataclass(frozen=True)
class RegressionEntry:
    """One headless run a preset must keep passing.

    Attributes:
        scenario: one of `sim2d.SCENARIOS`.
        seed: the world's seed, >= 0.
        agents: agent count for scenarios that take one (None: the scenario's default).
        duration_s: stop after this much simulated time (None: until done).
        expect: metric name (a key of `EXPECTABLE_METRICS`) → Expectation, in file order.
    """

    scenario: str
    seed: int
    agents: int | None = None
    duration_s: float | None = None
    expect: Mapping[str, Expectation] = dataclasses.field(
        default_factory=lambda: types.MappingProxyType({})
    )

    def label(self) -> str:
        """`head_on seed 0` (plus the agent count when set)."""
        agents = f" agents {self.agents}" if self.agents is not None else ""
        return f"{self.scenario} seed {self.seed}{agents}"


@dataclass(frozen=True)
class Preset:
    """A named parameter set with what it must keep achieving.

    Attributes:
        name: matches `NAME_PATTERN`; the file stem it is saved under.
        description: what it was tuned for, and how.
        params: the parameter snapshot.
        regression: the runs `isp-studio check` replays.
        source: where it came from (a file path, `<upload>`, the ROS files), for messages only.
    """

    name: str
    description: str = ""
    params: Params = dataclasses.field(default_factory=Params)
    regression: tuple[RegressionEntry, ...] = ()
    source: str = ""


def check_name(name: Any, source: str = "preset name") -> str:
    """Return `name` if it fullmatches `NAME_PATTERN`; raise PresetError otherwise."""
    if not isinstance(name, str) or not NAME_RE.fullmatch(name):
        raise PresetError(
            source, f"must match {NAME_PATTERN} (letters, digits, _ and -), got {name!r}", "name"
        )
    return name


def default_name(stem: str) -> str:
    return stem if NAME_RE.fullmatch(stem) else "untitled"
