"""The guards `run_pipeline` adds around Algorithms 1 and 2, each from image quantities only.

- Hazard margins (`collision_course`): each object in the band with a negative potential is a
  hazard over its columns widened by a fraction of its image height (the ego's half-width).
- The collision-course cap (`capped_by_course`, `course_accel_cap`, `tau_rate_brake_cap`): an
  object on a collision course (`course`) caps the chosen command's acceleration whichever
  column is chosen.
- The memories of what the camera can no longer see whole: the τ of a label cut by the top or
  bottom edge (`tau_for_course`), the course weight and τ of one cut by or gone through a side
  edge (`side_memory`), and the side the steering stays off after a near object left the image
  there (`edge_memory`, `block_sides`).

docs/conventions.md gives the measurements behind each rule.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from .camera import PinholeCamera
from .control import Command, ControlSet, Hazards
from .course import (
    band_centroids,
    band_centroids_of_runs,
    braking_share,
    course_weight,
    current_bearing_rate,
    ego_share,
    size_ratio,
)
from .frame import Frame
from .params import Params, section_shape
from .state import PipelineState, grown, padded
from .tau import BRAKING_TAU_RATE_THRESHOLD, LabelRuns, LabelScales
from .transforms import hard_constraint, soft_potential


def braking_shares(
    labels: np.ndarray,
    course_tau: np.ndarray,
    scales: LabelScales,
    speed_mps: float,
    *,
    camera: PinholeCamera,
    params: Params,
) -> np.ndarray:
    """Per label of `labels` (indices), in [0, 1]: how much of its collision-course cap
    applies (`course.braking_share` of `course.ego_share`).

    Braking keeps away only the part of an object's approach that is the ego's own: a car
    coming at a standing ego closes in whatever it does, and the cap held the ego standing in
    its way (head_on seed 7, true TTC 0.98 s). The depth comes from the bottom edge, so a label
    cut by the image's bottom edge (its true bottom is lower, the depth nearer) or out of sight
    counts in full.
    """
    bottom = np.full(labels.shape, np.nan)
    seen = labels < scales.area_px.shape[0]
    index = labels[seen]
    bottom[seen] = np.where(scales.touches_bottom[index], np.nan, scales.bottom_row_px[index])
    share = ego_share(
        course_tau[labels],
        bottom,
        speed_mps,
        camera=camera,
        mount_height_m=params.camera.mount_height_m,
    )
    return braking_share(share)


def capped_by_course(
    command: Command,
    course: np.ndarray,
    course_tau: np.ndarray,
    tau: np.ndarray,
    rate: np.ndarray,
    hard_potential: np.ndarray,
    hard_rate: np.ndarray,
    scales: LabelScales,
    state: PipelineState,
    next_state: PipelineState,
    params: Params,
    *,
    dt_s: float,
    speed_mps: float,
    camera: PinholeCamera,
) -> tuple[np.ndarray, Command, PipelineState]:
    """The command with its acceleration capped by the objects on a collision course.

    Objects on a collision course cap the command's acceleration whichever column is chosen.
    The cap is applied to the chosen command, not to every column's a_max before the choice:
    capping every column alike erased the differences between columns that the control-set
    bias F_B^u reads, and a static obstacle dead ahead then held the ego creeping toward it at
    a constant τ instead of steering around it (docs/conventions.md).

    Each object's cap is weighted by its course weight times its braking share
    (`braking_shares`, from the ego's odometry speed `speed_mps`).

    Returns:
        (on_course, command, next_state): the (L,) mask of the labels that cap it (those out
        of sight that `side_memory` remembers included), the command, and the state.
    """
    control = params.control
    accel_shape = section_shape(control.accel_shape)
    weight, course_tau, next_state = side_memory(
        course, course_tau, scales, state, next_state, params, dt_s=dt_s
    )
    on_course = weight > 0.0
    # Labels out of sight have τ = +inf in the field: their potential comes from the coasted τ.
    course_potential, course_rate = hard_constraint(
        course_tau[on_course], section_shape(params.hard), -np.ones(int(on_course.sum()))
    )
    in_view = np.isfinite(tau[on_course])
    course_potential = np.where(in_view, hard_potential[on_course], course_potential)
    course_rate = np.where(in_view, hard_rate[on_course], course_rate)
    share = braking_shares(
        np.flatnonzero(on_course), course_tau, scales, speed_mps, camera=camera, params=params
    )
    braking = weight[on_course] * share
    cap = course_accel_cap(course_potential, course_rate, braking, params)
    cap = min(
        cap,
        tau_rate_brake_cap(
            course_tau[on_course],
            np.where(in_view, rate[on_course], -1.0),
            braking,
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


def side_memory(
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
    approaching. The edge memory keeps the steering off that side (`edge_memory`).

    Off by default: with the default 90° camera a person beside the ego, out of sight, is
    still there when the memory ends, and the ego then accelerated into it (crossing seeds
    0-49: contacts in 3 runs, none without it). With a 120° camera it keeps crossing free of
    contact with a true TTC of at least 0.87 s (docs/conventions.md).

    Args:
        course: (L,) this frame's course weights (`course.course_weight`).
        course_tau: (L,) the τ they were computed with (`tau_for_course`).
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
    was_at_side = padded(state.edge_side, size, 0)[:size] != 0
    assert next_state.exited_side is not None and next_state.course_weight is not None  # grown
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
    # Approaching when measured (τ then = coasted + age > 0), as in `tau_for_course`.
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


def tau_for_course(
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
    assert state.coasted_tau_s is not None and state.coast_age_s is not None  # grown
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


def collision_course(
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
            first_col=snapped(centre - half + 0.5 - margin),
            last_col=snapped(centre + half - 0.5 + margin),
        )
    bearing = np.arctan(u) + frame.heading_rad
    previous = state.bearing_history
    if previous is None or previous.shape[1] != size:
        previous = grown(replace(state, bearing_history=None), size, 1).bearing_history
        assert previous is not None  # grown
        if state.bearing_history is not None:
            previous[:, : state.bearing_history.shape[1]] = state.bearing_history
    history = np.concatenate([previous[1:], bearing[None, :]], axis=0)
    rate = current_bearing_rate(history, float(frame.heading_rad), tau, frame.dt_s)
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
COLUMN_SNAP_PX = 1e-6


def snapped(col: np.ndarray) -> np.ndarray:
    """`col` with values within COLUMN_SNAP_PX of a whole number set to it."""
    whole = np.round(col)
    return np.where(np.abs(col - whole) <= COLUMN_SNAP_PX, whole, col)


#: The edge memory's reach ramps over this window of the departing object's τ [s]: an object
#: that left the image with τ ≤ EDGE_MEMORY_FULL_TAU_S holds the whole half of the image (edge
#: to centre), one with τ ≥ EDGE_MEMORY_TAU_S holds nothing, and in between the held part grows
#: linearly from the edge. A ramp, not a threshold: the held columns move with τ, and τ a few
#: ulps either way cannot flip a half of the image (the rule was a step at 3 s, its centre).
EDGE_MEMORY_FULL_TAU_S = 2.5
EDGE_MEMORY_TAU_S = 3.5

#: A hold counted down to within this of 0 has ended [s]: `memory_s − k·dt` lands a few ulps
#: above or below 0 at its last frame, which would decide on the last bit whether the side is
#: held one frame more.
EDGE_HOLD_END_S = 1e-9


def edge_reach(tau: np.ndarray) -> np.ndarray:
    """The part of its half of the image (0 to 1, from the edge) an object that left the image
    with τ `tau` holds: 1 at τ ≤ EDGE_MEMORY_FULL_TAU_S, 0 at τ ≥ EDGE_MEMORY_TAU_S, linear
    between; 0 where τ is NaN or negative (receding: nothing to meet)."""
    tau = np.asarray(tau, dtype=np.float64)
    span = EDGE_MEMORY_TAU_S - EDGE_MEMORY_FULL_TAU_S
    with np.errstate(invalid="ignore"):
        reach = np.clip((EDGE_MEMORY_TAU_S - tau) / span, 0.0, 1.0)
        return np.where(np.isfinite(tau) & (tau >= 0.0), reach, 0.0)


#: The slowest an edge hold runs down, as a fraction of time (`edge_hold_rate`): an object
#: beside a standing ego may walk off, so a hold still ends, four times later.
EDGE_HOLD_MIN_RATE = 0.25
#: From this odometry speed up a hold runs down with time [m/s]: walking pace, the speed at
#: which the ego gets past a person beside it within a hold of about a second.
EDGE_HOLD_FULL_SPEED_MPS = 1.0


def edge_hold_rate(speed_mps: float) -> float:
    """How fast an edge hold runs down, in seconds per second: the ego's speed over
    EDGE_HOLD_FULL_SPEED_MPS, within [EDGE_HOLD_MIN_RATE, 1].

    An object that left the view beside the ego stays beside it until the ego has driven past
    it. Counted in time alone, a hold ran out while the ego stood beside a person it could no
    longer see, and it then turned into them (crowd seed 29). Continuous in the speed.
    """
    return min(max(speed_mps / EDGE_HOLD_FULL_SPEED_MPS, EDGE_HOLD_MIN_RATE), 1.0)


def edge_memory(
    scales: LabelScales,
    state: PipelineState,
    params: Params,
    *,
    dt_s: float,
    speed_mps: float,
) -> tuple[tuple[float, float], tuple[float, float], np.ndarray]:
    """The edge holds and reaches after this frame, and the edge each label touches now.

    An approaching object that touched the left or right image edge in the previous frame and
    is gone now has left the field of view beside the vehicle, where the camera cannot see it:
    the steering stays off that side for `control.edge_memory_s` (run down by `edge_hold_rate`
    of the ego's odometry speed `speed_mps`), over the part of the half (from the edge) its τ
    asks for (`edge_reach`; the largest of the objects that left, and of the side's current
    hold while it lasts). A side's reach is 0 when its hold is 0.
    """
    side = np.zeros(scales.area_px.shape[0], dtype=np.int8)
    side[scales.touches_left] = -1
    side[scales.touches_right] = 1
    side[0] = 0
    step = dt_s * edge_hold_rate(speed_mps)
    holds = [h - step if h - step > EDGE_HOLD_END_S else 0.0 for h in state.edge_hold_s]
    reaches = [r if h > 0.0 else 0.0 for h, r in zip(holds, state.edge_reach, strict=True)]
    memory_s = params.control.edge_memory_s
    previous = state.edge_side
    if memory_s > 0 and previous is not None:
        gone = np.ones(previous.shape[0], dtype=bool)  # labels beyond this image's max too
        n = min(previous.shape[0], side.shape[0])
        gone[:n] = scales.area_px[:n] == 0
        tau = np.full(previous.shape[0], np.nan)
        m = min(previous.shape[0], state.tau_s.shape[0])
        tau[:m] = state.tau_s[:m]
        reach = np.where(gone, edge_reach(tau), 0.0)
        for i, edge in enumerate((-1, 1)):
            new = float(reach[previous == edge].max(initial=0.0))
            if new > 0.0:
                holds[i] = memory_s
                reaches[i] = max(reaches[i], new)
    return (holds[0], holds[1]), (reaches[0], reaches[1]), side


def block_sides(
    cset: ControlSet,
    hold: tuple[float, float],
    camera: PinholeCamera,
    reach: tuple[float, float] = (1.0, 1.0),
) -> ControlSet:
    """`cset` with the held part of each held half of the image a hard constraint.

    A side held with reach r blocks the columns between its edge and (1 − r) times the edge's
    bearing: a left hold those with bearing > (1 − r)·(the left edge's bearing), a right hold
    those with bearing < (1 − r)·(the right edge's); r = 1 is the half from edge to centre,
    the straight-ahead bearing excluded.
    """
    blocked = np.zeros(cset.eroded_potential.shape[0], dtype=bool)
    bearings = camera.bearings()
    if hold[0] > 0:
        blocked |= bearings > (1.0 - reach[0]) * float(camera.column_bearing(-0.5))
    if hold[1] > 0:
        blocked |= bearings < (1.0 - reach[1]) * float(camera.column_bearing(camera.width_px - 0.5))
    return replace(
        cset,
        eroded_potential=np.where(blocked, -np.inf, cset.eroded_potential),
        eroded_rate=np.where(blocked, 0.0, cset.eroded_rate),
        a_max=np.where(blocked, cset.a_min, cset.a_max),
    )


def course_accel_cap(
    potential: np.ndarray, rate: np.ndarray, weight: np.ndarray, params: Params
) -> float:
    """The largest acceleration the objects on a collision course allow the command.

    Per object the cap of its hazard, c = a_min where its potential is -inf, else
    C_s(k_p·p + k_d·ṗ; accel_shape) (`course_cap: all`) or a_hi (`hard`), blended by its course
    weight w (`course.course_weight`): a_hi − w·(a_hi − c), continuous in w. The minimum over
    the objects, +inf when there are none.
    """
    control = params.control
    shape = section_shape(control.accel_shape)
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
