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

from .camera import PinholeCamera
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
from .course import (
    COURSE_WINDOW_FRAMES,
    band_centroids,
    band_centroids_of_runs,
    bearing_rate,
    course_weight,
    size_ratio,
)
from .field import ISPField, rounded_field, trusted_field
from .frame import Frame
from .params import Params, ShapeSection
from .tau import (
    BRAKING_TAU_RATE_THRESHOLD,
    LabelRuns,
    LabelScales,
    braking_adequate,
    fit_tau,
    fit_tau_odometry,
    measure_label_runs,
    tau_rate,
    with_span_heights,
)
from .transforms import ShapeParams, hard_constraint, soft_potential

#: The shortest frame interval accepted. Rates are differences over dt: below about 1e-308 s
#: (subnormal) they overflow, and no camera delivers frames a nanosecond apart.
MIN_DT_S = 1e-9

#: Labels a state has room for before it grows (it grows by doubling, never shrinks).
_INITIAL_LABELS = 64


@dataclass(frozen=True)
class PipelineState:
    """What the pipeline remembers between frames, per label id.

    Attributes:
        scale_history: (K, L) scale per frame, oldest first, NaN where not measured.
        tau_s: (L,) the previous frame's τ per label (NaN where none).
        frames: number of frames run so far.
        bearing_history: (COURSE_WINDOW_FRAMES, L) heading-stabilised bearing of each label's
            centre in the band, oldest first, NaN where absent (see `course`).
        edge_side: (L,) int8, the image edge each label touched in the previous frame (-1 left,
            +1 right, 0 neither).
        edge_hold_s: (left, right) time the steering stays off that side because a near
            object left the image there (`control.edge_memory_s`).
        odometry: the ego's recent poses and the labels' camera bearings, for the "odometry"
            τ estimator (None until it first runs).
        coasted_tau_s: (L,) each label's latest measured τ, advanced at τ̇ = −1 (constant
            velocity) over the frames since; NaN where never measured. The τ of a label whose
            scale cannot be measured now (cut by the image edge), for the course test.
        coast_age_s: (L,) time since that measurement [s] (+inf where never measured).
        course_weight: (L,) each label's course weight in the latest frame it was seen whole
            across (in view, touching neither the left nor the right edge; 0 where never).
        course_age_s: (L,) time since that frame [s] (+inf where never).
        exited_side: (L,) bool, the label left the image through its left or right edge and has
            not been seen since.
    """

    scale_history: np.ndarray
    tau_s: np.ndarray
    frames: int = 0
    bearing_history: np.ndarray | None = None
    edge_side: np.ndarray | None = None
    edge_hold_s: tuple[float, float] = (0.0, 0.0)
    odometry: Odometry | None = None
    coasted_tau_s: np.ndarray | None = None
    coast_age_s: np.ndarray | None = None
    course_weight: np.ndarray | None = None
    course_age_s: np.ndarray | None = None
    exited_side: np.ndarray | None = None


@dataclass(frozen=True)
class Odometry:
    """The ego's motion over the τ window, dead-reckoned from the frames' speed and heading.

    Attributes:
        xy_m: (K, 2) ego position per frame in a frame fixed at the start of the run, oldest
            first, NaN before the first frame. Frame k's `speed_mps` is the speed driven since
            frame k−1 (what odometry reports), so p_k = p_{k−1} + v_k·Δt·(cos, sin) of the mean
            of the two headings.
        heading_rad: (K,) ego heading per frame (unwrapped: consecutive values differ by less
            than π), NaN before the first frame.
        bearing_rad: (K, L) camera bearing of each label's mean pixel column per frame, NaN
            where the label was not seen.
    """

    xy_m: np.ndarray
    heading_rad: np.ndarray
    bearing_rad: np.ndarray


def initial_state(window_frames: int = 12, labels: int = _INITIAL_LABELS) -> PipelineState:
    """An empty state: no label has been seen."""
    return PipelineState(
        scale_history=np.full((window_frames, labels), np.nan),
        tau_s=np.full(labels, np.nan),
    )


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
            that still cap it (`_exited_hazards`).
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


def _resized(array: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """`array` (2-D, oldest row first) as (rows, cols): its newest rows and first columns kept,
    the rest NaN."""
    kept = array[-rows:, :cols]
    out = np.full((rows, cols), np.nan)
    out[rows - kept.shape[0] :, : kept.shape[1]] = kept
    return out


def _grown(state: PipelineState, labels: int, window: int) -> PipelineState:
    """`state` with room for `labels` label ids and a history of `window` frames."""
    history, tau = state.scale_history, state.tau_s
    size = history.shape[1]
    if labels > size:
        size = max(labels, 2 * size)
    if history.shape != (window, size):
        history = _resized(history, window, size)
    if tau.shape[0] != size:
        tau = np.concatenate([tau, np.full(size - tau.shape[0], np.nan)])
    bearings = state.bearing_history
    if bearings is None:
        bearings = np.full((COURSE_WINDOW_FRAMES, size), np.nan)
    elif bearings.shape[1] != size:
        bearings = _resized(bearings, bearings.shape[0], size)
    odometry = state.odometry
    if odometry is not None and odometry.bearing_rad.shape != (window, size):
        odometry = Odometry(
            _resized(odometry.xy_m, window, 2),
            _resized(odometry.heading_rad[:, np.newaxis], window, 1)[:, 0],
            _resized(odometry.bearing_rad, window, size),
        )
    coasted, age = state.coasted_tau_s, state.coast_age_s
    if coasted is None or age is None:
        coasted, age = np.full(size, np.nan), np.full(size, np.inf)
    elif coasted.shape[0] != size:
        coasted = np.concatenate([coasted, np.full(size - coasted.shape[0], np.nan)])
        age = np.concatenate([age, np.full(size - age.shape[0], np.inf)])
    return PipelineState(
        history,
        tau,
        state.frames,
        bearings,
        odometry=odometry,
        coasted_tau_s=coasted,
        coast_age_s=age,
        course_weight=_padded(state.course_weight, size, 0.0),
        course_age_s=_padded(state.course_age_s, size, np.inf),
        exited_side=_padded(state.exited_side, size, False),
    )


def _padded(array: np.ndarray | None, size: int, fill: float | bool) -> np.ndarray:
    """`array` (1-D) extended with `fill` to `size` entries; all `fill` when None."""
    if array is None:
        return np.full(size, fill)
    if array.shape[0] >= size:
        return array
    return np.concatenate([array, np.full(size - array.shape[0], fill, dtype=array.dtype)])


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
    state = _grown(state, count, window)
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
    assert state.coasted_tau_s is not None and state.coast_age_s is not None  # _grown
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


#: A past sample whose direction is this close to 90° off the current optical axis (cos below
#: this) is dropped: its depth along the axis is near 0 and the rotation correction explodes.
_MIN_AXIS_COS = 0.1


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
        return np.where(now >= _MIN_AXIS_COS, scales * ratio, np.nan)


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

    course_tau = _course_tau(tau, scales, next_state, params, dt_s=frame.dt_s)
    course, hazards, next_state = _collision_course(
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
    )
    decision = sd_control(
        cset,
        camera=camera,
        desired_bearing_rad=desired_bearing_rad,
        desired_accel=frame.desired_accel,
        soft_shape=_shape(params.soft),
        guidance_gain=control.guidance_gain,
        control_set_gain=control.control_set_gain,
        inertia=control.inertia,
    )
    adequate = _braking_adequate_in_band(fields.band_labels, tau, rate)
    command = replace(decision.command, braking_adequate=adequate)
    on_course, command, next_state = _capped_by_course(
        command,
        course,
        course_tau,
        tau,
        rate,
        fields,
        scales,
        state,
        next_state,
        params,
        dt_s=frame.dt_s,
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
        band_source: what `_collision_course` reads the band from: its label image, or its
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
        np.where(receding, np.inf, tau), _shape(params.hard), np.where(receding, 0.0, rate)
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
) -> tuple[ControlSet, PipelineState]:
    """Algorithm 1 on the band with the hazards' margins, then the edge memory's blocked side
    (`_edge_memory`, `_block_sides`); the state with this frame's edge sides and holds."""
    control = params.control
    cset = control_set(
        fields.band_potential,
        fields.band_rate,
        k_p=control.k_p,
        k_d=control.k_d,
        accel_shape=_shape(control.accel_shape),
        band_reduce=control.band_reduce,
        erosion_width_px=erosion_width_px(
            camera.width_px, erosion_width_frac=control.erosion_width_frac
        ),
        hazards=hazards,
        erosion_edge=control.erosion_edge,
        column_weights=weights,
    )
    hold, edge_side = _edge_memory(scales, state, params, dt_s=dt_s)
    next_state = replace(next_state, edge_side=edge_side, edge_hold_s=hold)
    if hold[0] > 0 or hold[1] > 0:
        cset = _block_sides(cset, hold, camera)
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


def _capped_by_course(
    command: Command,
    course: np.ndarray,
    course_tau: np.ndarray,
    tau: np.ndarray,
    rate: np.ndarray,
    fields: _HardFields,
    scales: LabelScales,
    state: PipelineState,
    next_state: PipelineState,
    params: Params,
    *,
    dt_s: float,
) -> tuple[np.ndarray, Command, PipelineState]:
    """The command with its acceleration capped by the objects on a collision course.

    Objects on a collision course cap the command's acceleration whichever column is chosen.
    The cap is applied to the chosen command, not to every column's a_max before the choice:
    capping every column alike erased the differences between columns that the control-set
    bias F_B^u reads, and a static obstacle dead ahead then held the ego creeping toward it at
    a constant τ instead of steering around it (docs/conventions.md).

    Returns:
        (on_course, command, next_state): the (L,) mask of the labels that cap it (those out
        of sight that `_side_memory` remembers included), the command, and the state.
    """
    control = params.control
    accel_shape = _shape(control.accel_shape)
    hard_potential, hard_rate = fields.hard_potential, fields.hard_rate
    weight, course_tau, next_state = _side_memory(
        course, course_tau, scales, state, next_state, params, dt_s=dt_s
    )
    on_course = weight > 0.0
    # Labels out of sight have τ = +inf in the field: their potential comes from the coasted τ.
    course_potential, course_rate = hard_constraint(
        course_tau[on_course], _shape(params.hard), -np.ones(int(on_course.sum()))
    )
    in_view = np.isfinite(tau[on_course])
    course_potential = np.where(in_view, hard_potential[on_course], course_potential)
    course_rate = np.where(in_view, hard_rate[on_course], course_rate)
    cap = _course_accel_cap(course_potential, course_rate, weight[on_course], params)
    cap = min(
        cap,
        tau_rate_brake_cap(
            course_tau[on_course],
            np.where(in_view, rate[on_course], -1.0),
            weight[on_course],
            brake=control.tau_rate_brake,
            horizon_s=control.tau_rate_horizon_s,
            hard_max_s=params.hard.range_max,
            accel_max=accel_shape.range_max,
        ),
    )
    if cap < command.accel:
        # Inside the allowed set: [a_min, a_max] contains every value between a_min and accel.
        command = replace(command, accel=max(cap, accel_shape.range_min))
    return on_course, command, next_state


def _side_memory(
    course: np.ndarray,
    course_tau: np.ndarray,
    scales: LabelScales,
    state: PipelineState,
    next_state: PipelineState,
    params: Params,
    *,
    dt_s: float,
) -> tuple[np.ndarray, np.ndarray, PipelineState]:
    """Course weights and τ that remember objects cut by, or gone through, a side edge.

    The course test reads the bearing rate of an object's centre. Cut by the left or right
    image edge, the visible part's centre follows the edge, not the object, and its width
    shrinks: the weight of a person walking into the path fell to 0 as it reached the edge,
    and the ego, steering away, accelerated into it (crossing: true TTC 0.2 s). Gone through
    the side, it was forgotten at once. Such a label keeps the weight it had when last seen
    whole across (the larger of that and its current one) until that is
    `control.course_memory_s` old (0 = off, the default); once out of sight its τ is its
    latest measurement advanced at τ̇ = −1, floored at one frame interval, if that was
    approaching. The edge memory keeps the steering off that side (`_edge_memory`).

    Off by default: with the default 90° camera a person beside the ego, out of sight, is
    still there when the memory ends, and the ego then accelerated into it (crossing seeds
    0-49: contacts in 3 runs, none without it). With a 120° camera it keeps crossing free of
    contact with a true TTC of at least 0.87 s (docs/conventions.md).

    Args:
        course: (L,) this frame's course weights (`course.course_weight`).
        course_tau: (L,) the τ they were computed with (`_course_tau`).
        scales: this frame's label scales.
        state: the previous frame's state (its `edge_side`: the labels at a side edge then).
        next_state: this frame's state so far (coasted τ and ages include this frame).

    Returns:
        (weight, tau, next_state): the weights and τ for the acceleration cap, (L,) each,
        and the state with the remembered weights.
    """
    size = course.shape[0]
    count = min(size, scales.area_px.shape[0])
    visible = np.zeros(size, dtype=bool)
    visible[:count] = scales.area_px[:count] > 0
    side = np.zeros(size, dtype=bool)
    side[:count] = visible[:count] & (scales.touches_left[:count] | scales.touches_right[:count])
    was_at_side = _padded(state.edge_side, size, 0)[:size] != 0
    assert next_state.exited_side is not None and next_state.course_weight is not None  # _grown
    assert next_state.course_age_s is not None
    exited = (next_state.exited_side[:size] | was_at_side) & ~visible
    whole = visible & ~side
    remembered = np.where(whole, course, next_state.course_weight[:size])
    with np.errstate(over="ignore"):  # saturating at +inf: older than any memory
        age = np.where(whole, 0.0, next_state.course_age_s[:size] + dt_s)
    recent = (side | exited) & (age <= params.control.course_memory_s)
    weight = np.where(recent, np.maximum(course, remembered), course)
    assert next_state.coasted_tau_s is not None and next_state.coast_age_s is not None
    coasted, coast_age = next_state.coasted_tau_s[:size], next_state.coast_age_s[:size]
    # Approaching when measured (τ then = coasted + age > 0), as in `_course_tau`.
    with np.errstate(over="ignore", invalid="ignore"):  # -inf + inf: NaN, not approaching
        approaching = np.isfinite(coasted) & (coasted + coast_age > 0.0)
    gone = exited & recent & approaching
    tau = np.where(gone, np.maximum(coasted, dt_s), course_tau)
    # Only approaching objects count (a remembered weight does not revive a receding one).
    weight = np.where(np.isfinite(tau) & (tau > 0.0), weight, 0.0)
    weight[0] = 0.0
    return (
        weight,
        tau,
        replace(next_state, course_weight=remembered, course_age_s=age, exited_side=exited),
    )


def _course_tau(
    tau: np.ndarray, scales: LabelScales, state: PipelineState, params: Params, *, dt_s: float
) -> np.ndarray:
    """τ for the collision-course test: `tau`, except for labels cut by the top or bottom edge.

    Such a label is blocked (τ = 0) because its scale is not measurable, and with τ = 0 the
    course test has nothing to predict with (m = τ·u̇/a needs τ > 0). A person a metre ahead
    walking into the path is cut exactly then. Its τ is predicted instead from its latest
    measurement at constant velocity (τ̇ = −1) while that is at most `perception.memory_s`
    old and was approaching, floored at one frame interval (contact is near, not past); older,
    receding or never measured: 0, no course weight, as before.
    """
    assert state.coasted_tau_s is not None and state.coast_age_s is not None  # _grown
    count = scales.area_px.shape[0]
    cut = np.zeros(tau.shape[0], dtype=bool)
    cut[:count] = (scales.area_px > 0) & (scales.touches_top | scales.touches_bottom)
    cut[0] = False
    recent = cut & (state.coast_age_s <= params.perception.memory_s)
    # Approaching when measured (τ then = coasted + age > 0); a receding label stays receding.
    with np.errstate(over="ignore", invalid="ignore"):  # -inf + inf: NaN, not approaching
        recent &= np.isfinite(state.coasted_tau_s) & (state.coasted_tau_s + state.coast_age_s > 0.0)
    course_tau = tau.copy()
    course_tau[recent] = np.maximum(state.coasted_tau_s[recent], dt_s)
    return course_tau


def _collision_course(
    band_labels: np.ndarray | LabelRuns,
    tau: np.ndarray,
    state: PipelineState,
    params: Params,
    *,
    camera: PinholeCamera,
    frame: Frame,
    scales: LabelScales,
    potential: np.ndarray,
    rate: np.ndarray,
) -> tuple[np.ndarray, Hazards | None, PipelineState]:
    """The labels on a collision course (`course`), the band's hazards with their margins,
    and the next state.

    Each object in the band with a negative potential is a hazard over its columns widened on
    both sides by `control.margin_height_frac` of its image height (the ego's half-width is
    about that fraction of a typical object's height, at any range).
    """
    size = tau.shape[0]
    if isinstance(band_labels, LabelRuns):
        u, half_width = band_centroids_of_runs(band_labels, labels=size, camera=camera)
    else:
        u, half_width = band_centroids(band_labels, labels=size, camera=camera)
    # Each label's image height, NaN where absent: the hazard margins and the size ratio.
    height = np.full(size, np.nan)
    height[: scales.height_px.shape[0]] = scales.height_px
    hazards = None
    margin_frac = params.control.margin_height_frac
    in_band = np.flatnonzero(np.isfinite(u) & (potential[:size] < 0))
    if margin_frac > 0 and in_band.size:
        margin = margin_frac * np.nan_to_num(height[in_band], nan=0.0)
        centre = camera.cx_px - u[in_band] * camera.fx_px - 0.5
        half = half_width[in_band] * camera.fx_px
        hazards = Hazards(
            potential=potential[in_band],
            rate=rate[in_band],
            first_col=_snapped(centre - half + 0.5 - margin),
            last_col=_snapped(centre + half - 0.5 + margin),
        )
    bearing = np.arctan(u) + frame.heading_rad
    previous = state.bearing_history
    if previous is None or previous.shape[1] != size:
        previous = _grown(replace(state, bearing_history=None), size, 1).bearing_history
        assert previous is not None  # _grown
        if state.bearing_history is not None:
            previous[:, : state.bearing_history.shape[1]] = state.bearing_history
    history = np.concatenate([previous[1:], bearing[None, :]], axis=0)
    rate = bearing_rate(history, frame.dt_s)
    ratio = size_ratio(height, half_width, fx_px=camera.fx_px, ego_radius_m=params.vehicle.radius_m)
    weight = course_weight(
        tau, u, half_width, rate, margin=params.control.course_margin, size=ratio
    )
    return weight, hazards, replace(state, bearing_history=history)


#: Hazard ends within this of a whole column are that column [px]. The ends are rebuilt from
#: the rounded centroid and width, so an end meant to be a whole number (a run's first column
#: plus a whole-pixel margin, common) lands a few ulps to either side, and ceil/floor would
#: then add or drop a column on the last bit (about 10 % of spans at 640 px). Ends that truly
#: fall within 1e-6 px of a whole number are as rare as any other value.
_COLUMN_SNAP_PX = 1e-6


def _snapped(col: np.ndarray) -> np.ndarray:
    """`col` with values within _COLUMN_SNAP_PX of a whole number set to it."""
    whole = np.round(col)
    return np.where(np.abs(col - whole) <= _COLUMN_SNAP_PX, whole, col)


#: Only objects that left the image with τ below this count for the edge memory [s].
EDGE_MEMORY_TAU_S = 3.0


def _edge_memory(
    scales: LabelScales, state: PipelineState, params: Params, *, dt_s: float
) -> tuple[tuple[float, float], np.ndarray]:
    """The edge holds after this frame, and the edge each label touches now.

    A near object (τ < EDGE_MEMORY_TAU_S) that touched the left or right image edge in the
    previous frame and is gone now has left the field of view beside the vehicle, where the
    camera cannot see it: the steering stays off that side for `control.edge_memory_s`.
    """
    side = np.zeros(scales.area_px.shape[0], dtype=np.int8)
    side[scales.touches_left] = -1
    side[scales.touches_right] = 1
    side[0] = 0
    left, right = (max(0.0, h - dt_s) for h in state.edge_hold_s)
    memory_s = params.control.edge_memory_s
    previous = state.edge_side
    if memory_s > 0 and previous is not None:
        gone = np.ones(previous.shape[0], dtype=bool)  # labels beyond this image's max too
        n = min(previous.shape[0], side.shape[0])
        gone[:n] = scales.area_px[:n] == 0
        tau = np.full(previous.shape[0], np.nan)
        m = min(previous.shape[0], state.tau_s.shape[0])
        tau[:m] = state.tau_s[:m]
        near = np.isfinite(tau) & (tau >= 0.0) & (tau < EDGE_MEMORY_TAU_S)  # receding: not near
        left_now = gone & near & (previous == -1)
        right_now = gone & near & (previous == 1)
        left = memory_s if left_now.any() else left
        right = memory_s if right_now.any() else right
    return (left, right), side


def _block_sides(cset: ControlSet, hold: tuple[float, float], camera: PinholeCamera) -> ControlSet:
    """`cset` with the held half of the image (edge to centre) a hard constraint."""
    blocked = np.zeros(cset.eroded_potential.shape[0], dtype=bool)
    bearings = camera.bearings()
    if hold[0] > 0:
        blocked |= bearings > 0
    if hold[1] > 0:
        blocked |= bearings < 0
    return replace(
        cset,
        eroded_potential=np.where(blocked, -np.inf, cset.eroded_potential),
        eroded_rate=np.where(blocked, 0.0, cset.eroded_rate),
        a_max=np.where(blocked, cset.a_min, cset.a_max),
    )


def _course_accel_cap(
    potential: np.ndarray, rate: np.ndarray, weight: np.ndarray, params: Params
) -> float:
    """The largest acceleration the objects on a collision course allow the command.

    Per object the cap of its hazard, c = a_min where its potential is -inf, else
    C_s(k_p·p + k_d·ṗ; accel_shape) (`course_cap: all`) or a_hi (`hard`), blended by its course
    weight w (`course.course_weight`): a_hi − w·(a_hi − c), continuous in w. The minimum over
    the objects, +inf when there are none.
    """
    control = params.control
    shape = _shape(control.accel_shape)
    if potential.size == 0:
        return math.inf
    hi = shape.range_max
    if control.course_cap == "hard":
        own = np.full(potential.shape, hi)
    else:
        finite = np.isfinite(potential)
        u = control.k_p * np.where(finite, potential, 0.0) + control.k_d * rate
        own = soft_potential(u, shape)  # soft_constraint's potential, bit for bit
    own = np.where(np.isneginf(potential), shape.range_min, own)
    return float(np.min(hi - weight * (hi - own)))


def tau_rate_brake_cap(
    tau_s: np.ndarray,
    tau_rate: np.ndarray,
    weight: np.ndarray,
    *,
    brake: float,
    horizon_s: float,
    hard_max_s: float,
    accel_max: float = 1.0,
) -> float:
    """The acceleration cap of eq. (9) used as a decision: brake harder when braking is not
    adequate.

    Per object, deficit = clip((−0.5 − τ̇)/0.5, 0, 1) is 0 while the current deceleration
    stops short of contact (τ̇ >= −0.5, Lee 1976) and 1 without any braking (τ̇ = −1), and
    urgency = clip((horizon_s − τ)/(horizon_s − hard_max_s), 0, 1) rises from 0 at the horizon
    to 1 where the hard constraint begins. With k = weight·deficit·urgency, the cap is
    min over objects of `a_hi − (a_hi + brake)·k` (normalised acceleration): `a_hi` (full
    throttle, no restriction) at k = 0, −brake at k = 1; +inf when no object counts or brake
    is 0. It is continuous in (τ, τ̇): a last-bit change of an estimate changes the cap by as
    little, where an on/off test of τ̇ >= −0.5 would flip between no braking and full braking.

    Args:
        tau_s, tau_rate: (N,) τ [s] and τ̇ of the candidate objects (those on a collision
            course); non-approaching ones (τ <= 0, non-finite) and non-finite τ̇ are ignored.
        weight: (N,) their course weights in [0, 1].
        brake: the largest extra braking, normalised (0 = off).
        horizon_s: objects with τ >= horizon_s do not count.
        hard_max_s: where urgency reaches 1 (the hard range's upper end).
        accel_max: a_hi, the accel range's upper end (the cap where k = 0).

    Reference: eq. (9).
    """
    if brake <= 0.0 or tau_s.size == 0:
        return math.inf
    ok = np.isfinite(tau_s) & (tau_s > 0.0) & np.isfinite(tau_rate)
    if not ok.any():
        return math.inf
    deficit = np.clip((BRAKING_TAU_RATE_THRESHOLD - tau_rate[ok]) / 0.5, 0.0, 1.0)
    span = max(horizon_s - hard_max_s, 1e-6)
    urgency = np.clip((horizon_s - tau_s[ok]) / span, 0.0, 1.0)
    k = weight[ok] * deficit * urgency
    return float(np.min(accel_max - (accel_max + brake) * k))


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
def _shape(section: ShapeSection) -> ShapeParams:
    """`section.shape()`, cached per (immutable) section."""
    return section.shape()


@lru_cache(maxsize=16)
def _camera_and_weights(
    width_px: int, height_px: int, hfov_deg: float, decay_left: float, decay_right: float
) -> tuple[PinholeCamera, np.ndarray]:
    """The camera for this image size and its per-column yaw-decay weights (read-only)."""
    camera = PinholeCamera.from_hfov(width_px, height_px, hfov_deg)
    weights = yaw_decay_weights(camera.bearings(), decay_left=decay_left, decay_right=decay_right)
    weights.flags.writeable = False
    return camera, weights
