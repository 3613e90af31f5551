"""One frame through the whole ISP pipeline: perception → fields → control.

`run_pipeline(frame, params, state)` measures the scale of every label, turns the scale history
into τ and τ̇ per label, maps them through C_h into the hard field F, and runs Algorithms 1 and 2
on the horizon band. It returns every intermediate (for the studio's views) and the next state;
it never mutates its inputs.

Cost: everything before the gather works per label, not per pixel: C_h is evaluated once per
label and the images are built by indexing those per-label values with the label image. With
`full=False` only the band rows are gathered (the path used when nothing is displayed).

The full-frame work is one comparison pass that encodes the label image as horizontal runs of
equal labels (`tau.label_runs`), one scan of its result, and, with `full=True`, one run-wise
fill of both channels (`np.repeat`) that writes each output pixel once. Everything else is
O(runs), O(labels) or O(width). The fields are wrapped without the public constructor's O(H*W)
validation: they are gathered from C_h's per-label tables rounded to float32 by the field's own
rule, which makes the tables, and so every pixel, a valid field. `tests/test_fastpath.py` checks
every output against the straightforward per-pixel computation. Measured costs:
`benchmarks/RESULTS.md`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import Literal, cast

import numpy as np

from . import guards
from .camera import MIN_AXIS_COS, PinholeCamera
from .control import (
    Command,
    ControlSet,
    Decision,
    Hazards,
    band_rows,
    control_set,
    erosion_width_px,
    sd_control,
    yaw_decay_weights,
)
from .field import ISPField, rounded_field, trusted_field
from .frame import Frame
from .guards import tau_rate_brake_cap
from .params import Params, section_shape
from .state import Odometry, PipelineState, grown, initial_state
from .tau import (
    LabelRuns,
    LabelScales,
    braking_adequate,
    fit_tau,
    fit_tau_odometry,
    measure_label_runs,
    tau_rate,
    with_span_heights,
)
from .transforms import hard_constraint

__all__ = [
    "MIN_DT_S",
    "Odometry",
    "PipelineOutput",
    "PipelineState",
    "estimate_tau",
    "initial_state",
    "run_pipeline",
    "stabilised_scales",
    "tau_rate_brake_cap",
]

#: The shortest frame interval accepted. Rates are differences over dt: below about 1e-308 s
#: (subnormal) they overflow, and no camera delivers frames a nanosecond apart.
MIN_DT_S = 1e-9


@dataclass(frozen=True)
class PipelineOutput:
    """Every intermediate of one frame. Per-label arrays are indexed by label id.

    Attributes:
        state: the state to pass to the next frame.
        scales: the per-label scale measurement.
        tau_s: (L,) τ per label; +inf for label 0 and for labels not approaching.
        tau_rate: (L,) τ̇ per label (0 where unknown).
        hard_potential, hard_rate: (L,) C_h per label (the lookup tables of the hard field).
        band: the rows of the horizon band.
        hard_field: the full-frame hard field F, or None when run with full=False.
        control_set: Algorithm 1's result.
        decision: Algorithm 2's result, with the command.
        timings_ms: wall time of each stage, in milliseconds.
        on_course: (L,) bool, labels on a collision course; their hazard caps the
            acceleration of every column (`course`). It includes the labels out of sight
            that still cap it (`guards.side_memory`).
    """

    state: PipelineState
    scales: LabelScales
    tau_s: np.ndarray
    tau_rate: np.ndarray
    hard_potential: np.ndarray
    hard_rate: np.ndarray
    band: slice
    hard_field: ISPField | None
    control_set: ControlSet
    decision: Decision
    timings_ms: dict[str, float]
    on_course: np.ndarray | None = None

    @property
    def command(self) -> Command:
        """The chosen command."""
        return self.decision.command

    def tau_image(self, labels: np.ndarray) -> np.ndarray:
        """The τ image of `labels` (float32, +inf where nothing)."""
        return np.take(self.tau_s.astype(np.float32), labels)


def estimate_tau(
    scales: LabelScales,
    state: PipelineState,
    params: Params,
    *,
    dt_s: float,
    camera: PinholeCamera | None = None,
    speed_mps: float = 0.0,
    heading_rad: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, PipelineState]:
    """τ and τ̇ per label from this frame's scales and the history in `state`.

    A label is measured when it is at least `min_scale_px` tall and its vertical extent is not
    cut by the top or bottom image edge (the height is the scale; see `tau.LabelScales`).
    A label with a measurement but no history is handled by `perception.first_seen`: "block"
    sets τ = 0 (inside any hard range that starts at 0: fail safe), "ignore" sets +inf.
    A label cut by the top or bottom edge is blocked (τ = 0): with a level camera that only
    happens when it is nearer than fx·mount_height/(H/2) (1.3 m for the default camera), and
    its scale then says nothing about its motion.

    The "odometry" estimator also needs the camera and the frame's odometry (`speed_mps`,
    `heading_rad`): earlier scales are first expressed in the current camera orientation
    (`stabilised_scales`), then `tau.tau_from_scale_odometry` takes the ego's travel out.
    """
    perception = params.perception
    window = 2 if perception.estimator == "two_frame" else perception.window_frames
    degrees: dict[str, Literal[1, 2, "auto"]] = {
        "least_squares_accel": 2,
        "least_squares_auto": "auto",
    }
    degree = degrees.get(perception.estimator, 1)
    count = scales.area_px.shape[0]
    state = grown(state, count, window)
    size = state.tau_s.shape[0]

    scale = np.full(size, np.nan)
    scale[:count] = scales.height_px
    visible = np.zeros(size, dtype=bool)
    visible[:count] = scales.area_px > 0
    visible[0] = False
    cut = np.zeros(size, dtype=bool)
    cut[:count] = scales.touches_top | scales.touches_bottom
    measured = visible & ~cut & (scale >= perception.min_scale_px)
    scale[~measured] = np.nan

    history = np.concatenate([state.scale_history[1:], scale[None, :]], axis=0)
    tau = np.full(size, np.inf)
    odometry = None
    if perception.estimator == "odometry":
        if camera is None:
            raise ValueError("the odometry estimator needs the camera")
        odometry = _next_odometry(
            state.odometry, scales, camera, window, size, dt_s, speed_mps, heading_rad
        )
        stable = stabilised_scales(history[:, measured], odometry, measured)
        travel = _travel_m(odometry)
        fitted = fit_tau_odometry(
            stable, float(dt_s), travel, float(speed_mps), perception.memory_s
        )
    else:
        # `tau_from_scale_history` without its input checks, which cost as much as the line
        # fit: the history holds NaN or heights sqrt(12·var + 1) >= 1, and `_check_frame`
        # checked dt_s.
        fitted = fit_tau(history[:, measured], float(dt_s), degree)
    tau[measured] = fitted

    first_seen = measured & np.isnan(tau)
    tau[first_seen] = 0.0 if perception.first_seen == "block" else np.inf
    tau[visible & cut] = 0.0
    tau[0] = np.inf
    prev = state.tau_s

    rate = cast(np.ndarray, tau_rate(tau, prev, dt_s))  # an array for an array τ
    rate[first_seen] = 0.0
    remembered = np.where(visible, tau, np.nan)
    fresh = measured & ~first_seen
    assert state.coasted_tau_s is not None and state.coast_age_s is not None  # grown
    # Saturating: with frame intervals near the float range an age overflows to +inf (older
    # than any memory) and a coasted τ to -inf (past), which is what they mean.
    with np.errstate(over="ignore"):
        coasted = np.where(fresh, tau, state.coasted_tau_s - dt_s)
        age = np.where(fresh, 0.0, state.coast_age_s + dt_s)
    return (
        tau,
        rate,
        PipelineState(
            history,
            remembered,
            state.frames + 1,
            state.bearing_history,
            odometry=odometry,
            coasted_tau_s=coasted,
            coast_age_s=age,
            course_weight=state.course_weight,
            course_age_s=state.course_age_s,
            exited_side=state.exited_side,
        ),
    )


def _next_odometry(
    previous: Odometry | None,
    scales: LabelScales,
    camera: PinholeCamera,
    window: int,
    size: int,
    dt_s: float,
    speed_mps: float,
    heading_rad: float,
) -> Odometry:
    """`previous` (sized `window` × `size`) advanced by this frame's pose and bearings."""
    if previous is None:
        previous = Odometry(
            np.full((window, 2), np.nan), np.full(window, np.nan), np.full((window, size), np.nan)
        )
    last_xy, last_heading = previous.xy_m[-1], previous.heading_rad[-1]
    # Wrapped first: any finite heading is an angle, and the difference of two huge ones could
    # overflow.
    wrapped = math.remainder(float(heading_rad), math.tau)
    if np.isnan(last_heading):
        xy, heading = np.zeros(2), wrapped
    else:
        # Unwrapped: the heading changes by far less than π per frame.
        turn = math.remainder(wrapped - math.remainder(float(last_heading), math.tau), math.tau)
        heading = float(last_heading) + turn
        mid = 0.5 * (heading + float(last_heading))
        step = float(speed_mps) * float(dt_s)
        with np.errstate(over="ignore", invalid="ignore"):
            xy = last_xy + step * np.array([math.cos(mid), math.sin(mid)])
        if not np.isfinite(xy).all():
            # A frame interval or speed so large that the travel overflows: odometry restarts.
            xy = np.zeros(2)
    bearing = np.full(size, np.nan)
    count = scales.center_col_px.shape[0]
    bearing[:count] = np.arctan2(camera.cx_px - scales.center_col_px, camera.fx_px)
    return Odometry(
        np.concatenate([previous.xy_m[1:], xy[None, :]]),
        np.concatenate([previous.heading_rad[1:], [heading]]),
        np.concatenate([previous.bearing_rad[1:], bearing[None, :]]),
    )


def stabilised_scales(scales: np.ndarray, odometry: Odometry, labels: np.ndarray) -> np.ndarray:
    """Past scales expressed in the current camera orientation.

    s ∝ 1/Z with Z = R·cos θ the depth along the optical axis of an object at range R and
    bearing θ. Had the camera already pointed as it does now at frame j, the object's bearing
    would have been θ_j + ψ_j − ψ_now, so its scale s_j·cos θ_j / cos(θ_j + ψ_j − ψ_now). Only
    the ego's rotation is taken out; its translation is the estimator's business. A sample
    whose corrected direction is nearly perpendicular to the axis is dropped (NaN).

    Args:
        scales: (K, M) scales of the labels selected by `labels`, NaN where not measured.
        odometry: the window's poses and bearings (K rows).
        labels: (L,) bool mask selecting the M columns of `odometry.bearing_rad`.
    """
    bearing = odometry.bearing_rad[:, labels]
    turned = (odometry.heading_rad - odometry.heading_rad[-1])[:, np.newaxis]
    # NaN bearings or headings (not seen, before the first frame) give NaN, as missing.
    with np.errstate(invalid="ignore"):
        now = np.cos(bearing + turned)
        ratio = np.cos(bearing) / now
        return np.where(now >= MIN_AXIS_COS, scales * ratio, np.nan)


def _travel_m(odometry: Odometry) -> np.ndarray:
    """D_j: the ego's displacement from frame j to now along the current optical axis [m]."""
    heading = odometry.heading_rad[-1]
    axis = np.array([math.cos(heading), math.sin(heading)])
    travel = (odometry.xy_m[-1] - odometry.xy_m) @ axis
    # Frames before the first one have no pose; their scales are NaN anyway.
    travel_m: np.ndarray = np.nan_to_num(travel, nan=0.0)
    return travel_m


def run_pipeline(
    frame: Frame, params: Params, state: PipelineState, *, full: bool = True
) -> PipelineOutput:
    """Run perception, the hard field and Algorithms 1 and 2 on one frame.

    Args:
        frame: the camera frame and the guidance command.
        params: the parameter snapshot for this frame.
        state: the state returned with the previous frame (or `initial_state()`).
        full: also build the full-frame hard field (for display); the command is the same.

    Returns:
        Every intermediate, the command and the next state.

    Raises:
        ValueError: naming the field, if `frame.dt_s` is not finite and >= MIN_DT_S or
            `frame.desired_bearing_rad`, `frame.desired_accel`, `frame.heading_rad` or
            `frame.speed_mps` is not
            finite (a NaN accel would reach the command; an infinite heading would NaN the
            bearing history), or `frame.column_span_px` is not a (W, 2) array of NaN rows or
            0 <= top <= bottom <= H. A finite θ_d is used wrapped into [-pi, pi].
    """
    _check_frame(frame)
    # A bearing is an angle: wrapped into [-pi, pi] (exactly unchanged there) so that a finite
    # but huge θ_d cannot overflow the guidance bias's |θ_i - θ_d| in degrees.
    desired_bearing_rad = math.remainder(float(frame.desired_bearing_rad), math.tau)
    timings: dict[str, float] = {}
    start = time.perf_counter()
    labels = frame.labels
    height, width = labels.shape
    control = params.control
    camera, weights = _camera_and_weights(
        width, height, params.camera.hfov_deg, control.yaw_decay_left, control.yaw_decay_right
    )

    scales, runs, tau, rate, next_state = _perceive(frame, params, state, camera)
    lap = time.perf_counter()
    timings["perception"] = (lap - start) * 1e3

    fields = _hard_fields(labels, runs, tau, rate, params, full=full)
    hard_potential, hard_rate = fields.hard_potential, fields.hard_rate
    lap2 = time.perf_counter()
    timings["fields"] = (lap2 - lap) * 1e3

    course_tau = guards.tau_for_course(tau, scales, next_state, params, dt_s=frame.dt_s)
    course, hazards, next_state = guards.collision_course(
        fields.band_source,
        course_tau,
        next_state,
        params,
        camera=camera,
        frame=frame,
        scales=scales,
        potential=hard_potential,
        rate=hard_rate,
    )
    cset, next_state = _control_set_with_edge_memory(
        fields,
        hazards,
        scales,
        state,
        next_state,
        params,
        camera=camera,
        weights=weights,
        dt_s=frame.dt_s,
        speed_mps=frame.speed_mps,
    )
    decision = sd_control(
        cset,
        camera=camera,
        desired_bearing_rad=desired_bearing_rad,
        desired_accel=frame.desired_accel,
        soft_shape=section_shape(params.soft),
        guidance_gain=control.guidance_gain,
        control_set_gain=control.control_set_gain,
        inertia=control.inertia,
    )
    adequate = _braking_adequate_in_band(fields.band_labels, tau, rate)
    command = replace(decision.command, braking_adequate=adequate)
    on_course, command, next_state = guards.capped_by_course(
        command,
        course,
        course_tau,
        tau,
        rate,
        hard_potential,
        hard_rate,
        scales,
        state,
        next_state,
        params,
        dt_s=frame.dt_s,
        speed_mps=frame.speed_mps,
        camera=camera,
    )
    decision = replace(decision, command=command)
    timings["control"] = (time.perf_counter() - lap2) * 1e3
    timings["total"] = (time.perf_counter() - start) * 1e3
    return PipelineOutput(
        state=next_state,
        scales=scales,
        tau_s=tau,
        tau_rate=rate,
        hard_potential=hard_potential,
        hard_rate=hard_rate,
        band=fields.band,
        hard_field=fields.hard_field,
        control_set=cset,
        decision=decision,
        timings_ms=timings,
        on_course=on_course,
    )


def _perceive(
    frame: Frame, params: Params, state: PipelineState, camera: PinholeCamera
) -> tuple[LabelScales, LabelRuns | None, np.ndarray, np.ndarray, PipelineState]:
    """Perception: the label scales (and the runs they came from; heights from the column
    spans when the frame has them), then τ and τ̇ per label."""
    scales, runs = measure_label_runs(frame.labels)
    if frame.column_span_px is not None:
        scales = with_span_heights(scales, frame.labels, frame.column_span_px)
    tau, rate, next_state = estimate_tau(
        scales,
        state,
        params,
        dt_s=frame.dt_s,
        camera=camera,
        speed_mps=frame.speed_mps,
        heading_rad=frame.heading_rad,
    )
    return scales, runs, tau, rate, next_state


@dataclass(frozen=True)
class _HardFields:
    """The hard field of one frame: C_h per label, the band, and the field gathered from them.

    Attributes:
        hard_potential, hard_rate: (L,) C_h per label (float64, before rounding).
        band: the rows of the horizon band.
        hard_field: the full-frame field, or None when not asked for.
        band_potential, band_rate: (B, W) the field's band rows (float32).
        band_labels: every label of the band at least once (its pixels or its runs' labels).
        band_source: what `collision_course` reads the band from: its label image, or its
            runs when the frame was measured run by run.
    """

    hard_potential: np.ndarray
    hard_rate: np.ndarray
    band: slice
    hard_field: ISPField | None
    band_potential: np.ndarray
    band_rate: np.ndarray
    band_labels: np.ndarray
    band_source: np.ndarray | LabelRuns


def _hard_fields(
    labels: np.ndarray,
    runs: LabelRuns | None,
    tau: np.ndarray,
    rate: np.ndarray,
    params: Params,
    *,
    full: bool,
) -> _HardFields:
    """C_h once per label, and the band (and, with `full`, the whole image) gathered from it."""
    control = params.control
    # C_h once per label; the images are lookups of these tables. τ < 0 is a receding object:
    # no contact, so it costs no potential (as τ = +inf), unlike C_h of a negative τ, which
    # would brake for an object pulling away (docs/conventions.md).
    receding = tau < 0.0
    hard_potential, hard_rate = hard_constraint(
        np.where(receding, np.inf, tau), section_shape(params.hard), np.where(receding, 0.0, rate)
    )
    # Rounded to float32 by the field's own overflow rule (a potential below float32's range is
    # -inf with rate 0, a rate beyond it saturates), so that every table entry, and hence every
    # gathered pixel, is a valid field value. A bare astype would turn such a rate into inf.
    tables = rounded_field(hard_potential, hard_rate, np.dtype(np.float32))
    table_potential, table_rate = tables.potential, tables.rate
    band = _band_rows(labels.shape[0], control.horizon_frac, control.band_height_frac)
    hard_field = None
    band_source: np.ndarray | LabelRuns
    if runs is None:  # An image without pixels: nothing to speed up, take the plain path.
        band_labels = band_source = labels[band]
        if full:
            hard_field = ISPField(np.take(table_potential, labels), np.take(table_rate, labels))
        band_potential = np.take(table_potential, band_labels)
        band_rate = np.take(table_rate, band_labels)
    else:
        band_runs = band_source = runs.band(band)
        band_labels = band_runs.labels
        if full:
            # Valid by construction, so the O(H*W) checks of ISPField() are skipped: every
            # pixel is a copy of an entry of `tables`, a valid field. Both channels live in one
            # block: two separate 1.2 MB arrays per frame made glibc return and re-fault their
            # pages every other frame (333 minor faults per frame, +0.35 ms at 640x480); one
            # 2.4 MB block is reused in place (9 faults per frame).
            channels = runs.gather(np.stack([table_potential, table_rate]))
            hard_field = trusted_field(channels[0], channels[1])
            band_potential = hard_field.potential[band]
            band_rate = hard_field.rate[band]
        else:
            band_potential, band_rate = band_runs.gather(np.stack([table_potential, table_rate]))
    return _HardFields(
        hard_potential=hard_potential,
        hard_rate=hard_rate,
        band=band,
        hard_field=hard_field,
        band_potential=band_potential,
        band_rate=band_rate,
        band_labels=band_labels,
        band_source=band_source,
    )


def _control_set_with_edge_memory(
    fields: _HardFields,
    hazards: Hazards | None,
    scales: LabelScales,
    state: PipelineState,
    next_state: PipelineState,
    params: Params,
    *,
    camera: PinholeCamera,
    weights: np.ndarray,
    dt_s: float,
    speed_mps: float,
) -> tuple[ControlSet, PipelineState]:
    """Algorithm 1 on the band with the hazards' margins, then the edge memory's blocked side
    (`edge_memory`, `block_sides`); the state with this frame's edge sides and holds."""
    control = params.control
    cset = control_set(
        fields.band_potential,
        fields.band_rate,
        k_p=control.k_p,
        k_d=control.k_d,
        accel_shape=section_shape(control.accel_shape),
        band_reduce=control.band_reduce,
        erosion_width_px=erosion_width_px(
            camera.width_px, erosion_width_frac=control.erosion_width_frac
        ),
        hazards=hazards,
        erosion_edge=control.erosion_edge,
        column_weights=weights,
    )
    hold, reach, edge_side = guards.edge_memory(
        scales, state, params, dt_s=dt_s, speed_mps=speed_mps
    )
    next_state = replace(next_state, edge_side=edge_side, edge_hold_s=hold, edge_reach=reach)
    if hold[0] > 0 or hold[1] > 0:
        cset = guards.block_sides(cset, hold, camera, reach)
    return cset, next_state


def _check_frame(frame: Frame) -> None:
    """Refuse the frame's non-finite scalars at the boundary instead of letting them propagate."""
    dt_s = float(frame.dt_s)
    if not (math.isfinite(dt_s) and dt_s >= MIN_DT_S):
        raise ValueError(f"frame.dt_s must be finite and >= {MIN_DT_S:g} s, got {dt_s!r}")
    for name in ("desired_bearing_rad", "desired_accel", "heading_rad", "speed_mps"):
        value = float(getattr(frame, name))
        if not math.isfinite(value):
            raise ValueError(f"frame.{name} must be finite, got {value!r}")
    span = frame.column_span_px
    if span is not None:
        height, width = frame.labels.shape
        if not (
            isinstance(span, np.ndarray)
            and span.shape == (width, 2)
            and np.issubdtype(span.dtype, np.floating)
        ):
            got = getattr(span, "shape", type(span).__name__)
            raise ValueError(
                f"frame.column_span_px must be a ({width}, 2) float array (one [top, bottom] "
                f"per column of the {height}x{width} label image), got {got}"
            )
        top, bottom = span[:, 0], span[:, 1]
        none = np.isnan(top) & np.isnan(bottom)
        with np.errstate(invalid="ignore"):
            ordered = (top >= 0.0) & (top <= bottom) & (bottom <= height)
        bad = ~(none | ordered)
        if bad.any():
            col = int(np.flatnonzero(bad)[0])
            raise ValueError(
                f"frame.column_span_px: column {col} must be NaN or 0 <= top <= bottom <= "
                f"{height}, got {span[col].tolist()}"
            )


def _braking_adequate_in_band(band_labels: np.ndarray, tau: np.ndarray, rate: np.ndarray) -> bool:
    """Eq. (9) on the approaching label with the smallest τ in the band (True if there is none).

    `band_labels` holds every label of the band at least once (the band's pixels or runs).
    """
    present = np.zeros(tau.shape[0], dtype=bool)
    present[band_labels] = True  # a presence mask: no sort, unlike np.unique
    approaching = present & np.isfinite(tau) & (tau > 0)
    if not approaching.any():
        return True
    urgent = np.flatnonzero(approaching)[np.argmin(tau[approaching])]
    return bool(braking_adequate(rate[urgent]))


# Per-parameter constants, cached: a run uses one camera and a few parameter snapshots, and
# rebuilding them every frame (dataclass validation, W transcendental calls) cost more than the
# per-label work. The sections are frozen and hashable; the cached arrays are read-only.


@lru_cache(maxsize=16)
def _band_rows(height_px: int, horizon_frac: float, band_height_frac: float) -> slice:
    """`band_rows`, cached per image height and band parameters."""
    return band_rows(height_px, horizon_frac=horizon_frac, band_height_frac=band_height_frac)


@lru_cache(maxsize=16)
def _camera_and_weights(
    width_px: int, height_px: int, hfov_deg: float, decay_left: float, decay_right: float
) -> tuple[PinholeCamera, np.ndarray]:
    """The camera for this image size and its per-column yaw-decay weights (read-only)."""
    camera = PinholeCamera.from_hfov(width_px, height_px, hfov_deg)
    weights = yaw_decay_weights(camera.bearings(), decay_left=decay_left, decay_right=decay_right)
    weights.flags.writeable = False
    return camera, weights
