"""The search space of `isp-studio tune`, derived from the parameter declarations.

Nothing here states a bound: every dimension comes from a declaration in `isp.params` (read when
called, so a changed declaration changes the space):

- a closed choice (`Spec.choices`) or a bool is categorical;
- an int is an integer range `[lo, hi]`, a float a continuous one;
- `Spec.log` samples on a log scale, from `lo` (one `step` when `lo` is 0, where a log scale
  cannot start) to `hi`;
- an open end is moved inward to the nearest float, so every sample is a valid value;
- a user may narrow a numeric range (`KEY=LO:HI`), never widen it.

`range_min` and `range_max` of one shape section must stay ordered (a cross-field rule of the
declarations): when both are searched, `range_max` is sampled above the sampled `range_min`;
when one is, it is sampled on the side of the base's other end (`suggest`).

`DEFAULT_KEYS` is the set tuned when `--params` is not given, `--params all` every
`tunable_keys()`. The robot itself (camera, size and limits of the vehicle: `ROBOT_KEYS`) is
what a controller is tuned for, not part of the controller, so `all` leaves it out; naming such a
key explicitly still tunes it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from ..isp.params import Leaf, Params, declarations, from_flat

if TYPE_CHECKING:
    import optuna

__all__ = [
    "DEFAULT_KEYS",
    "ROBOT_KEYS",
    "Dimension",
    "parse_params",
    "search_space",
    "suggest",
    "tunable_keys",
]

#: Tuned when `--params` is not given: the keys the hand tuning of the shipped presets moved and
#: whose comments in `isp/params.py` record a decisive effect (the guidance against the hard
#: field, the acceleration shape's hold point, the hazard margins, the course weight), plus the
#: hard range itself.
DEFAULT_KEYS = (
    "hard.range_max",
    "hard.alpha",
    "control.guidance_gain",
    "control.margin_height_frac",
    "control.course_margin",
    "control.accel_shape.translation",
    "control.accel_shape.alpha",
    "vehicle.cruise_speed_mps",
)

#: Prefixes of the keys that describe the robot (its camera, size and limits), left out of
#: `--params all`.
ROBOT_KEYS = (
    "camera.",
    "vehicle.max_speed_mps",
    "vehicle.max_accel_mps2",
    "vehicle.max_decel_mps2",
    "vehicle.max_yaw_rate_radps",
    "vehicle.radius_m",
)


@dataclass(frozen=True)
class Dimension:
    """One searched parameter.

    Attributes:
        path: the dotted key (`control.k_p`).
        kind: float, int, bool or str (a closed choice).
        low: the smallest value sampled (numeric kinds; None for categorical).
        high: the largest value sampled (numeric kinds; None for categorical).
        log: sampled on a log scale.
        choices: the categories (bool and str kinds).
    """

    path: str
    kind: type
    low: float | None = None
    high: float | None = None
    log: bool = False
    choices: tuple[Any, ...] | None = None

    def describe(self) -> str:
        """`control.k_p in [0.05, 100] (log)` or `control.band_reduce in {min, mean}`."""
        if self.choices is not None:
            return f"{self.path} in {{{', '.join(map(str, self.choices))}}}"
        scale = " (log)" if self.log else ""
        return f"{self.path} in [{self.low:g}, {self.high:g}]{scale}"


def _bounds(leaf: Leaf) -> tuple[float, float, bool] | None:
    """(low, high, log) of a numeric declaration, or None when it cannot be searched."""
    spec = leaf.spec
    if spec.lo is None or spec.hi is None:
        return None
    low, high = float(spec.lo), float(spec.hi)
    if spec.lo_open:
        low = math.nextafter(low, math.inf)
    if spec.hi_open:
        high = math.nextafter(high, -math.inf)
    if spec.log and low <= 0.0:
        if spec.step is None or spec.step <= 0.0:
            return None
        low = max(low, float(spec.step))
    if leaf.kind is int:
        low, high = float(math.ceil(low)), float(math.floor(high))
    if not low < high:
        return None
    return low, high, spec.log


def _dimension(leaf: Leaf) -> Dimension | None:
    if leaf.spec.choices is not None:
        return Dimension(leaf.path, leaf.kind, choices=tuple(leaf.spec.choices))
    if leaf.kind is bool:
        return Dimension(leaf.path, bool, choices=(False, True))
    bounds = _bounds(leaf)
    if bounds is None:
        return None
    low, high, log = bounds
    return Dimension(leaf.path, leaf.kind, low, high, log)


def tunable_keys() -> tuple[str, ...]:
    """Every searchable declared key except the robot's (`ROBOT_KEYS`), in declaration order."""
    return tuple(
        leaf.path
        for leaf in declarations()
        if not leaf.path.startswith(ROBOT_KEYS) and _dimension(leaf) is not None
    )


def search_space(
    keys: Sequence[str], narrow: dict[str, tuple[float, float]] | None = None
) -> tuple[Dimension, ...]:
    """The dimensions of `keys`, in declaration order.

    Args:
        keys: dotted parameter keys.
        narrow: key → (low, high) within the declared range, for numeric keys.

    Raises:
        ValueError: for an unknown key (with the closest known one), a declaration that cannot
            be searched (no bounds), a repeated key, or a narrowing that is not numeric, is
            reversed or leaves the declared range.
    """
    import difflib

    narrow = narrow or {}
    leaves = {leaf.path: leaf for leaf in declarations()}
    repeated = sorted({key for key in keys if list(keys).count(key) > 1})
    if repeated:
        raise ValueError(f"parameter {', '.join(repeated)} is listed twice")
    for key in keys:
        if key not in leaves:
            hint = difflib.get_close_matches(key, leaves, n=1)
            extra = f" (did you mean {hint[0]}?)" if hint else ""
            raise ValueError(f"unknown parameter {key!r}{extra}")
    dims = []
    for path, leaf in leaves.items():
        if path not in keys:
            continue
        dim = _dimension(leaf)
        if dim is None:
            raise ValueError(f"{path}: its declaration has no range to search")
        if path in narrow:
            low, high = narrow[path]
            if dim.choices is not None:
                raise ValueError(f"{path}: a choice cannot be narrowed to a range")
            assert dim.low is not None and dim.high is not None
            if not (dim.low <= low < high <= dim.high):
                raise ValueError(
                    f"{path}: the range {low:g}:{high:g} must be increasing and inside "
                    f"[{dim.low:g}, {dim.high:g}]"
                )
            dim = Dimension(path, dim.kind, low, high, dim.log)
        dims.append(dim)
    return tuple(dims)


def parse_params(text: str | None) -> tuple[tuple[Dimension, ...], str]:
    """`--params`: None → `DEFAULT_KEYS`, `all` → `tunable_keys()`, else `KEY[=LO:HI],...`.

    Returns:
        The dimensions and the canonical text (keys in declaration order, narrowings kept),
        which identifies the search space of a study.

    Raises:
        ValueError: as `search_space`, or for a malformed item.
    """
    if text is None:
        keys: list[str] = list(DEFAULT_KEYS)
        narrow: dict[str, tuple[float, float]] = {}
    elif text.strip() == "all":
        keys, narrow = list(tunable_keys()), {}
    else:
        keys, narrow = [], {}
        for item in (part.strip() for part in text.split(",")):
            if not item:
                raise ValueError(f"expected KEY or KEY=LO:HI separated by commas, got {text!r}")
            key, _, bounds = item.partition("=")
            keys.append(key.strip())
            if bounds:
                low_text, sep, high_text = bounds.partition(":")
                try:
                    if not sep:
                        raise ValueError
                    narrow[key.strip()] = (float(low_text), float(high_text))
                except ValueError:
                    raise ValueError(f"{key}: expected a range LO:HI, got {bounds!r}") from None
    dims = search_space(keys, narrow)
    canonical = ",".join(
        f"{dim.path}={dim.low!r}:{dim.high!r}" if dim.path in narrow else dim.path for dim in dims
    )
    return dims, canonical


def suggest(trial: optuna.Trial, dims: Sequence[Dimension], base: Params) -> Params:
    """The base parameters with every dimension sampled by `trial`.

    Raises:
        ParamError: if the sampled values break a cross-field rule other than the range order
            (none is declared today).
    """
    flat = base.flat()
    for dim in dims:
        if dim.choices is not None:
            flat[dim.path] = trial.suggest_categorical(dim.path, dim.choices)
            continue
        assert dim.low is not None and dim.high is not None
        low, high = dim.low, dim.high
        section, _, name = dim.path.rpartition(".")
        if name == "range_max":  # stays >= range_min (sampled already, or the base's)
            low = min(max(low, flat[f"{section}.range_min"]), high)
        elif name == "range_min" and f"{section}.range_max" not in {d.path for d in dims}:
            high = max(min(high, flat[f"{section}.range_max"]), low)
        if dim.kind is int:
            flat[dim.path] = trial.suggest_int(dim.path, int(low), int(high), log=dim.log)
        else:
            flat[dim.path] = trial.suggest_float(dim.path, low, high, log=dim.log)
    return from_flat(flat)
