"""The declaration of every parameter of the pipeline, the world and the studio.

One declaration per parameter gives its default, bounds, unit, step and help text. Validation
(here and in preset files), the studio's sliders and the preset schema all derive from these
declarations; nothing else states a default or a bound.

A section is a frozen dataclass whose fields carry a `Spec` in their metadata. `Params` holds one
instance of each section and is the immutable snapshot used for a whole tick.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import operator
import typing
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any, Literal

from .control import BandReduce, EdgePolicy
from .transforms import ShapeParams

# The closed choices, each declared once: the field's annotation and its `Spec.choices` (which
# validation, the preset schema, the studio's dropdowns and tune's search read) both come from
# it. `BandReduce` and `EdgePolicy` belong to the algorithms in control.py.
#: What an object on a collision course does to every column (`ControlParams.course_cap`).
CourseCap = Literal["hard", "all"]
#: τ of a label seen for the first time (`PerceptionParams.first_seen`).
FirstSeenPolicy = Literal["block", "ignore"]
#: How τ is estimated (`PerceptionParams.estimator`).
TauEstimator = Literal[
    "two_frame", "least_squares", "least_squares_accel", "least_squares_auto", "odometry"
]

#: The comparison of a bound: msgspec.Meta's keyword for it, the test, its symbol in messages.
BoundOp = Literal["ge", "gt", "le", "lt"]
_BOUND_TESTS: dict[str, tuple[Callable[[Any, Any], bool], str]] = {
    "ge": (operator.ge, ">="),
    "gt": (operator.gt, ">"),
    "le": (operator.le, "<="),
    "lt": (operator.lt, "<"),
}


def choices_of(choice: Any) -> tuple[str, ...]:
    """The values of a closed choice declared as `Literal[...]` (for `Spec.choices`)."""
    return typing.get_args(choice)


@dataclass(frozen=True)
class Spec:
    """What one parameter is: its bounds, unit, help text and, for a closed choice, the choices.

    `lo`/`hi` are inclusive unless `lo_open`/`hi_open` say otherwise. `step` is the slider step.
    `log` marks a parameter that spans decades: a search (`isp-studio tune`) samples it on a log
    scale, from `lo` (one `step` when `lo` is 0, where a log scale cannot start) to `hi`.
    """

    help: str
    unit: str = ""
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    step: float | None = None
    choices: tuple[str, ...] | None = None
    log: bool = False

    def bounds(self) -> tuple[tuple[BoundOp, float], ...]:
        """The bounds as (comparison, limit) pairs, lower first: what `check_value` tests and
        what the preset schema passes to msgspec (`msgspec.Meta(ge=..., lt=...)`)."""
        bounds: list[tuple[BoundOp, float]] = []
        if self.lo is not None:
            bounds.append(("gt" if self.lo_open else "ge", self.lo))
        if self.hi is not None:
            bounds.append(("lt" if self.hi_open else "le", self.hi))
        return tuple(bounds)


def param(default: Any, spec: Spec) -> Any:
    """Declare a dataclass field with its default and its `Spec`."""
    return field(default=default, metadata={"spec": spec})


class ParamError(ValueError):
    """A parameter value breaks its declaration. `path` is the dotted key, e.g. `hard.alpha`."""

    def __init__(self, path: str, message: str) -> None:
        super().__init__(f"{path}: {message}")
        self.path = path
        self.message = message


def check_value(path: str, value: Any, spec: Spec, kind: type) -> None:
    """Raise ParamError unless `value` satisfies `spec` (type, finiteness, bounds, choices)."""
    if spec.choices is not None:
        if value not in spec.choices:
            raise ParamError(path, f"must be one of {', '.join(spec.choices)}, got {value!r}")
        return
    if kind is bool:
        if not isinstance(value, bool):
            raise ParamError(path, f"expected a boolean, got {value!r}")
        return
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ParamError(path, f"expected a number, got {value!r}")
    if kind is int and not isinstance(value, int):
        raise ParamError(path, f"expected an integer, got {value!r}")
    if not math.isfinite(value):
        raise ParamError(path, f"must be finite, got {value!r}")
    for op, limit in spec.bounds():
        test, symbol = _BOUND_TESTS[op]
        if not test(value, limit):
            raise ParamError(path, f"must be {symbol} {limit:g}, got {value!r}")


def field_kind(section: type, name: str) -> type:
    """The Python type of a leaf field: float, int, bool or str (closed choices)."""
    return _field_kinds(section)[name]


@functools.cache
def _field_kinds(section: type) -> dict[str, type]:
    """`field_kind` of every leaf of a section class, from its resolved annotations."""
    hints = typing.get_type_hints(section)
    kinds: dict[str, type] = {}
    for f in dataclasses.fields(section):
        if "spec" not in f.metadata:
            continue
        hint = hints[f.name]
        if typing.get_origin(hint) is Literal:
            if f.metadata["spec"].choices != typing.get_args(hint):
                raise TypeError(
                    f"{section.__name__}.{f.name}: Spec.choices must be choices_of its "
                    f"annotation {hint}"
                )
            hint = str
        if hint not in (float, int, bool, str):
            raise TypeError(f"{section.__name__}.{f.name}: unsupported annotation {hint}")
        kinds[f.name] = hint
    return kinds


class _Section:
    """Shared behaviour of parameter sections: validation on construction, iteration of leaves."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            if "spec" in f.metadata:
                kind = field_kind(type(self), f.name)
                # Checked as given, so that a message shows the value as written.
                check_value(f.name, value, f.metadata["spec"], kind)
                # An integral float is fine for a float field (YAML `1` for `1.0`).
                if kind is float and isinstance(value, int) and not isinstance(value, bool):
                    object.__setattr__(self, f.name, float(value))
        self._check()

    def _check(self) -> None:
        """Rules that tie several fields together; raise ParamError."""


# ----------------------------------------------------------------------------------------------
# Shape sections: the Γ = <t, c_min, c_max, α, β> of a constraint transform.


@dataclass(frozen=True)
class ShapeSection(_Section):
    """Shape parameters Γ of a constraint transform (report eqs. 3 and 5)."""

    translation: float = param(
        0.0, Spec("shift of the transform (y for C_h, x for C_s)", lo=-1000.0, hi=1000.0, step=0.1)
    )
    range_min: float = param(0.0, Spec("lower bound of the range", lo=-1000.0, hi=1000.0, step=0.1))
    range_max: float = param(1.0, Spec("upper bound of the range", lo=-1000.0, hi=1000.0, step=0.1))
    alpha: float = param(
        1.0, Spec("shape α (scale)", lo=0.0, lo_open=True, hi=1000.0, step=0.1, log=True)
    )
    beta: float = param(
        1.0, Spec("shape β (exponent)", lo=0.0, lo_open=True, hi=1000.0, step=0.05, log=True)
    )

    def _check(self) -> None:
        if self.range_min > self.range_max:
            raise ParamError(
                "range_min",
                f"must be <= range_max ({self.range_max:g}), got {self.range_min:g}",
            )

    def shape(self) -> ShapeParams:
        """The transform's `ShapeParams`."""
        return ShapeParams(
            translation=self.translation,
            range_min=self.range_min,
            range_max=self.range_max,
            alpha=self.alpha,
            beta=self.beta,
        )


@functools.lru_cache(maxsize=16)
def section_shape(section: ShapeSection) -> ShapeParams:
    """`section.shape()`, cached per (immutable, hashable) section.

    The pipeline asks for four shapes every frame; a run uses a few parameter snapshots, and
    rebuilding them (dataclass validation) cost more than the per-label work.
    """
    return section.shape()


@dataclass(frozen=True)
class HardParams(ShapeSection):
    """C_h on τ [s]: τ in [range_min, range_max] is a hard constraint (-inf)."""

    translation: float = param(0.0, Spec("y-translation t_y of C_h", lo=-100.0, hi=100.0, step=0.1))
    range_min: float = param(
        0.0, Spec("lower end of the forbidden τ range", unit="s", lo=-10.0, hi=30.0, step=0.05)
    )
    range_max: float = param(
        1.5, Spec("upper end of the forbidden τ range", unit="s", lo=-10.0, hi=30.0, step=0.05)
    )
    alpha: float = param(
        25.0,
        Spec(
            "α: scale of the potential near the range",
            lo=0.0,
            lo_open=True,
            hi=500.0,
            step=0.5,
            log=True,
        ),
    )
    beta: float = param(
        1.0,
        Spec(
            "β: how fast the potential falls off away from the range",
            lo=0.0,
            lo_open=True,
            hi=10.0,
            step=0.05,
            log=True,
        ),
    )


@dataclass(frozen=True)
class SoftParams(ShapeSection):
    """C_s on bias values (guidance and control-set bias fields)."""

    translation: float = param(0.0, Spec("x-translation t_x of C_s", lo=-100.0, hi=100.0, step=0.1))
    range_min: float = param(-50.0, Spec("lowest bias potential", lo=-1000.0, hi=1000.0, step=1.0))
    range_max: float = param(50.0, Spec("highest bias potential", lo=-1000.0, hi=1000.0, step=1.0))
    alpha: float = param(
        # Gentle: 10° away from the goal costs about 5 units of potential, so a hazard of τ ≲ 6 s
        # (C_h ≈ -5 with the default hard shape) is worth steering around. 0.2 let the guidance
        # outweigh every finite hazard and the vehicle only braked (slalom: 6 collisions).
        0.02,
        Spec("α: steepness of the logistic", lo=0.0, lo_open=True, hi=100.0, step=0.005, log=True),
    )
    beta: float = param(
        1.0,
        Spec("β: asymmetry of the logistic", lo=0.0, lo_open=True, hi=100.0, step=0.05, log=True),
    )


@dataclass(frozen=True)
class AccelShapeParams(ShapeSection):
    """Γ_u: C_s from u = k_p·p + k_d·ṗ onto the normalised acceleration range (Algorithm 1)."""

    translation: float = param(
        -9.589,
        Spec("x-translation t_x: the u at which a_max is mid-range", lo=-100.0, hi=100.0, step=0.1),
    )
    range_min: float = param(
        -1.0, Spec("full brake (normalised acceleration)", lo=-1.0, hi=0.0, step=0.05)
    )
    range_max: float = param(
        1.0, Spec("full throttle (normalised acceleration)", lo=0.0, hi=1.0, step=0.05)
    )
    alpha: float = param(
        0.5563,
        Spec("α: steepness of a_max(u)", lo=0.0, lo_open=True, hi=100.0, step=0.05, log=True),
    )
    beta: float = param(
        1.0, Spec("β: asymmetry of a_max(u)", lo=0.0, lo_open=True, hi=100.0, step=0.05, log=True)
    )


# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ControlParams(_Section):
    """Algorithms 1 and 2: band, erosion, gains, guidance and control-set biases."""

    k_p: float = param(
        1.0, Spec("K_P: gain on the potential p", lo=0.0, hi=100.0, step=0.05, log=True)
    )
    k_d: float = param(
        0.0, Spec("K_D: gain on the potential rate ṗ", lo=-100.0, hi=100.0, step=0.05)
    )
    horizon_frac: float = param(
        # The camera is level, so the horizon is the principal row (0.5): every object taller
        # than the camera's mount height crosses it at any range. A band lower in the image
        # only sees objects nearer than fx·mount_height / (row − cy).
        0.5,
        Spec(
            "centre row of the horizon band, as a fraction of the image height",
            lo=0.0,
            hi=1.0,
            step=0.01,
        ),
    )
    band_height_frac: float = param(
        0.05,
        Spec("height of the band, as a fraction of the image height", lo=0.0, hi=1.0, step=0.01),
    )
    band_reduce: BandReduce = param(
        "min", Spec("how the band is reduced per column", choices=choices_of(BandReduce))
    )
    erosion_width_frac: float = param(
        0.10,
        Spec(
            "width of the erosion window w_θ, as a fraction of the image width",
            lo=0.0,
            hi=1.0,
            step=0.01,
        ),
    )
    margin_height_frac: float = param(
        0.6969,
        Spec(
            "each object's hazard is widened on both sides by this fraction of its image "
            "height: about the ego's half-width over a typical object height, so the "
            "margin grows as the object nears (0 = off)",
            lo=0.0,
            hi=5.0,
            step=0.05,
        ),
    )
    edge_memory_s: float = param(
        0.8591,
        Spec(
            "after a near object leaves the image at a side, the steering stays off that "
            "side for this long: the camera cannot see beside the vehicle; below walking "
            "pace it runs down slower, a quarter as fast standing (0 = off)",
            unit="s",
            lo=0.0,
            hi=10.0,
            step=0.1,
        ),
    )
    course_memory_s: float = param(
        0.0,
        Spec(
            "an object on a collision course cut by a side edge, or gone through it, keeps "
            "its course weight and caps the acceleration for this long (0 = off: it helps "
            "with a wide camera, not with the default 90°; see docs/conventions.md)",
            unit="s",
            lo=0.0,
            hi=10.0,
            step=0.1,
        ),
    )
    course_margin: float = param(
        2.999,
        Spec(
            "an object whose predicted miss distance at contact is below this many of its "
            "half-widths is on a collision course and limits the acceleration in every "
            "column; for an object as wide as the ego, scaled by (1 + r_ego/r_obj)/2 with "
            "r_ego/r_obj estimated from the object's image height; the limit weighs by the "
            "ego's share of the object's closing speed (0 = off)",
            lo=0.0,
            hi=20.0,
            step=0.1,
        ),
    )
    course_cap: CourseCap = param(
        # "all" is the safe default: with "hard" an object crossing on a constant bearing was
        # braked for only once inside the hard range, too late in 1 of 3 crossing seeds.
        "all",
        Spec(
            "what an object on a collision course does to every column: brake fully "
            "once it is a hard constraint (hard), or also cap a_max by its finite "
            "potential (all)",
            choices=choices_of(CourseCap),
        ),
    )
    erosion_edge: EdgePolicy = param(
        "open",
        Spec(
            "columns beyond the image edge: ignored (open) or -inf (blocked)",
            choices=choices_of(EdgePolicy),
        ),
    )
    tau_rate_brake: float = param(
        0.0,
        Spec(
            "eq. 9 as a decision: when braking is not adequate (τ̇ < −0.5) for an object "
            "on a collision course, the acceleration is capped, continuously from full "
            "throttle down to −tau_rate_brake, by deficit × urgency: deficit = "
            "(−0.5 − τ̇)/0.5 clipped to [0, 1], urgency rising from 0 at τ = "
            "tau_rate_horizon_s to 1 at the hard range's end (0 = off: eq. 9 is only "
            "displayed)",
            lo=0.0,
            hi=1.0,
            step=0.05,
        ),
    )
    tau_rate_horizon_s: float = param(
        4.0,
        Spec(
            "objects with τ beyond this do not take part in the eq. 9 decision",
            unit="s",
            lo=0.1,
            hi=30.0,
            step=0.1,
            log=True,
        ),
    )
    inertia: float = param(
        0.25,
        Spec(
            "columns within this potential of the best count as tied; ties go to the "
            "desired column",
            lo=0.0,
            hi=100.0,
            step=0.05,
            log=True,
        ),
    )
    yaw_decay_left: float = param(
        # >= 0.5 keeps every weight (0.5^85 at the edge of a 170° view) a normal float32 > 0.
        0.995,
        Spec(
            "per-degree weight on the field left of centre (w·F, Lemma 2)",
            lo=0.5,
            hi=1.0,
            step=0.001,
        ),
    )
    yaw_decay_right: float = param(
        # >= 0.5 keeps every weight (0.5^85 at the edge of a 170° view) a normal float32 > 0.
        0.995,
        Spec(
            "per-degree weight on the field right of centre (w·F, Lemma 2)",
            lo=0.5,
            hi=1.0,
            step=0.001,
        ),
    )
    guidance_gain: float = param(
        # Tuned with the other control defaults (docs/conventions.md, "The default, tuned").
        # Not 1.0: with the earlier shape (a_max = 0 at k_p·p = -6, τ ≈ 5.7 s) the bias 15° off
        # the goal (C_s(-15) = -7.4) outweighed an obstacle ahead until τ < 4.8 s, so the ego
        # crept toward it at a constant τ and never steered around (slalom stopped every seed).
        0.5504,
        Spec(
            "bias value per degree away from the desired bearing",
            unit="1/deg",
            lo=0.0,
            hi=100.0,
            step=0.05,
            log=True,
        ),
    )
    control_set_gain: float = param(
        0.0,
        Spec(
            "bias value per unit of a_max (prefers columns that allow more speed)",
            lo=0.0,
            hi=100.0,
            step=0.05,
        ),
    )
    accel_shape: AccelShapeParams = field(default_factory=AccelShapeParams)


@dataclass(frozen=True)
class PerceptionParams(_Section):
    """τ from the change of scale of segmented objects."""

    estimator: TauEstimator = param(
        "odometry",
        Spec(
            "τ estimator: two-frame s/ṡ − Δt; a least-squares line through 1/s (constant "
            "closing speed); a parabola (constant closing acceleration); auto: the parabola "
            "only where its curvature is significant, else the line; or odometry: 1/s fitted "
            "with the ego's own travel and rotation taken out (the object's velocity constant "
            "over the memory), no model choice",
            choices=choices_of(TauEstimator),
        ),
    )
    window_frames: int = param(
        90,
        Spec(
            "frames in the least-squares window (3 s at 30 Hz: pixel quantisation of a "
            "15 px object averages out)",
            lo=2,
            hi=120,
            step=1,
            log=True,
        ),
    )
    memory_s: float = param(
        1.0,
        Spec(
            "odometry estimator: samples are weighted by exp(−age/memory_s), so the "
            "object's own velocity may change on this time scale",
            unit="s",
            lo=0.05,
            hi=10.0,
            step=0.05,
            log=True,
        ),
    )
    first_seen: FirstSeenPolicy = param(
        "block",
        Spec(
            "τ of a label seen for the first time: block it (τ = 0, fail safe) or "
            "ignore it (τ = +inf) until it has a history",
            choices=choices_of(FirstSeenPolicy),
        ),
    )
    min_scale_px: float = param(
        3.0,
        Spec(
            "labels smaller than this are not measured (τ = +inf)",
            unit="px",
            lo=1.0,
            hi=100.0,
            step=0.5,
            log=True,
        ),
    )


@dataclass(frozen=True)
class CameraParams(_Section):
    """The ego's pinhole camera."""

    width_px: int = param(640, Spec("image width", unit="px", lo=16, hi=1920, step=16))
    height_px: int = param(480, Spec("image height", unit="px", lo=16, hi=1080, step=16))
    hfov_deg: float = param(
        90.0, Spec("horizontal field of view", unit="deg", lo=10.0, hi=170.0, step=1.0)
    )
    mount_height_m: float = param(
        1.0,
        Spec("height of the optical centre above the ground", unit="m", lo=0.1, hi=5.0, step=0.05),
    )
    max_range_m: float = param(
        60.0, Spec("longest ray the camera sees", unit="m", lo=1.0, hi=500.0, step=1.0)
    )


@dataclass(frozen=True)
class VehicleParams(_Section):
    """The ego vehicle: a unicycle with speed, acceleration and yaw-rate limits."""

    cruise_speed_mps: float = param(
        3.875, Spec("speed the guidance asks for", unit="m/s", lo=0.0, hi=30.0, step=0.1)
    )
    max_speed_mps: float = param(6.0, Spec("top speed", unit="m/s", lo=0.1, hi=40.0, step=0.1))
    max_accel_mps2: float = param(
        2.0, Spec("acceleration at accel = +1", unit="m/s²", lo=0.1, hi=20.0, step=0.1)
    )
    max_decel_mps2: float = param(
        6.0, Spec("deceleration at accel = -1", unit="m/s²", lo=0.1, hi=20.0, step=0.1)
    )
    max_yaw_rate_radps: float = param(
        1.5, Spec("yaw-rate limit", unit="rad/s", lo=0.05, hi=10.0, step=0.05)
    )
    steer_gain_per_s: float = param(
        2.5, Spec("yaw rate per radian of steering bearing", unit="1/s", lo=0.0, hi=20.0, step=0.1)
    )
    speed_gain_per_s: float = param(
        1.0,
        Spec(
            "guidance: desired accel per m/s of speed error (normalised)",
            unit="1/s",
            lo=0.0,
            hi=20.0,
            step=0.1,
        ),
    )
    radius_m: float = param(
        0.5, Spec("collision radius of the ego", unit="m", lo=0.1, hi=5.0, step=0.05)
    )


SECTION_NAMES = ("hard", "soft", "control", "perception", "camera", "vehicle")


@dataclass(frozen=True)
class Params:
    """The immutable parameter snapshot used for a whole tick."""

    hard: HardParams = field(default_factory=HardParams)
    soft: SoftParams = field(default_factory=SoftParams)
    control: ControlParams = field(default_factory=ControlParams)
    perception: PerceptionParams = field(default_factory=PerceptionParams)
    camera: CameraParams = field(default_factory=CameraParams)
    vehicle: VehicleParams = field(default_factory=VehicleParams)

    def to_dict(self) -> dict[str, Any]:
        """Nested plain dict (sections → keys → values), as written in preset files."""
        return dataclasses.asdict(self)

    def flat(self) -> dict[str, Any]:
        """Every leaf as `{"control.accel_shape.alpha": 0.8, ...}`."""
        return dict(iter_leaves(self))

    def replace(self, path: str, value: Any) -> Params:
        """A copy with the leaf at dotted `path` set to `value`; raises ParamError if invalid."""
        return from_flat({**self.flat(), path: value})


def iter_leaves(obj: Any, prefix: str = "") -> Iterator[tuple[str, Any]]:
    """(dotted path, value) for every leaf of a Params or a section, in declaration order."""
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        path = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(value):
            yield from iter_leaves(value, path + ".")
        else:
            yield path, value


@dataclass(frozen=True)
class Leaf:
    """One declared parameter: where it lives, its default, Python type and `Spec`."""

    path: str
    default: Any
    kind: type
    spec: Spec


def declarations(section: type = Params, prefix: str = "") -> list[Leaf]:
    """Every declared leaf parameter below `section`, in declaration order."""
    leaves: list[Leaf] = []
    for f in dataclasses.fields(section):
        path = f"{prefix}{f.name}"
        if "spec" in f.metadata:
            leaves.append(Leaf(path, f.default, field_kind(section, f.name), f.metadata["spec"]))
        else:
            child = f.default_factory
            leaves.extend(declarations(child, path + "."))  # type: ignore[arg-type]
    return leaves


def from_nested(data: dict[str, Any], section: type = Params, prefix: str = "") -> Any:
    """Build `section` from a nested dict; missing keys take defaults.

    Raises:
        ParamError: naming the dotted key path, for an unknown key, a wrong type, a value out of
            its bounds or a broken cross-field rule.
    """
    names = {f.name: f for f in dataclasses.fields(section)}
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        path = f"{prefix}{key}"
        if key not in names:
            raise ParamError(path, "unknown key")
        f = names[key]
        if "spec" in f.metadata:
            kwargs[key] = value  # checked by the section's __post_init__ (one validation path)
        else:
            if not isinstance(value, dict):
                raise ParamError(path, f"expected a mapping, got {value!r}")
            kwargs[key] = from_nested(value, f.default_factory, path + ".")  # type: ignore[arg-type]
    try:
        return section(**kwargs)
    except ParamError as err:
        raise ParamError(f"{prefix}{err.path}", err.message) from None


def from_flat(flat: dict[str, Any]) -> Params:
    """Build Params from `{"hard.alpha": 25.0, ...}`; raises ParamError like `from_nested`."""
    nested: dict[str, Any] = {}
    for path, value in flat.items():
        node = nested
        *parents, leaf = path.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    params: Params = from_nested(nested)
    return params
