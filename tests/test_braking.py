"""Eq. (9) as a decision (`pipeline.tau_rate_brake_cap`) and receding objects, by hand.

The rule (docstring of `tau_rate_brake_cap`): per object on a collision course,

    deficit = clip((−0.5 − τ̇)/0.5, 0, 1),  urgency = clip((horizon − τ)/(horizon − hard_max), 0, 1),
    k = w·deficit·urgency,                  cap = min over objects of a_hi − (a_hi + brake)·k,

+inf when brake <= 0, there are no objects or none is approaching (τ <= 0 or non-finite; a
non-finite τ̇ is ignored too). `run_pipeline` lowers the chosen command's accel to the cap (never
below a_min). Every expected value below is worked out in the comments from that rule; no value
was copied from a run. Each test says which rule it pins.

The last part pins issue 11 item 4 in the pipeline: "τ < 0 never lowers the potential or the
allowed acceleration" (a receding object costs what no object costs).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from isp_studio.isp.frame import Frame
from isp_studio.isp.params import Params
from isp_studio.isp.pipeline import initial_state, run_pipeline, tau_rate_brake_cap

# brake 0.8, horizon 4 s, hard range ends at 1.5 s (urgency span 2.5 s), a_hi = 1.
BRAKE, HORIZON_S, HARD_MAX_S = 0.8, 4.0, 1.5
KW = {"brake": BRAKE, "horizon_s": HORIZON_S, "hard_max_s": HARD_MAX_S, "accel_max": 1.0}


def cap_of(tau, rate, weight, **kwargs) -> float:
    """`tau_rate_brake_cap` on lists, with KW overridden by `kwargs`."""
    return tau_rate_brake_cap(
        np.array(tau, dtype=np.float64),
        np.array(rate, dtype=np.float64),
        np.array(weight, dtype=np.float64),
        **{**KW, **kwargs},
    )


class TestTauRateBrakeCap:
    @pytest.mark.parametrize("rate", [-0.4, -0.1, 0.0, 0.3, 2.0])
    @pytest.mark.parametrize("tau_s", [0.5, 2.0, 3.9])
    def test_adequate_braking_is_no_restriction(self, rate, tau_s):
        # Rule: τ̇ >= −0.5 (Lee 1976: the current deceleration stops short of contact) has
        # deficit 0, so k = 0 and the cap is a_hi (here 1), whatever τ and w. -0.5 itself is
        # the boundary and is not asserted. A deficit of (0 − τ̇)/0.5 (threshold 0 instead of
        # −0.5) would cap τ̇ = -0.4 at 1 − 1.8·0.8·u < 1; a missing clip would let τ̇ > −0.5
        # *raise* the cap above a_hi.
        assert cap_of([tau_s], [rate], [1.0]) == 1.0

    @pytest.mark.parametrize("tau_s", [0.2, 1.0, 1.4])
    def test_no_braking_inside_the_hard_range_end_gives_minus_brake(self, tau_s):
        # Rule: τ̇ = −1 (constant closing speed: no braking at all) has deficit 1; τ below the
        # hard range's end has urgency 1; with w = 1, k = 1 and the cap is
        # a_hi − (a_hi + brake) = −brake = −0.8. An urgency without the clip would exceed 1
        # there ((4 − 0.2)/2.5 = 1.52: cap −1.736).
        assert cap_of([tau_s], [-1.0], [1.0]) == pytest.approx(-BRAKE, abs=1e-12)

    def test_deficit_is_clipped_at_one(self):
        # Rule: deficit = clip(...) <= 1, so a τ̇ of −3 (faster than any constant closing
        # speed shows) brakes no harder than −1: −0.8, not 1 − 1.8·5 = −8.
        assert cap_of([1.0], [-3.0], [1.0]) == pytest.approx(-BRAKE, abs=1e-12)

    def test_a_middle_case_by_hand(self):
        # τ̇ = −0.8: deficit = (−0.5 + 0.8)/0.5 = 0.6. τ = 3: urgency = (4 − 3)/2.5 = 0.4.
        # w = 0.5: k = 0.5·0.6·0.4 = 0.12. cap = 1 − (1 + 0.8)·0.12 = 0.784.
        assert cap_of([3.0], [-0.8], [0.5]) == pytest.approx(0.784, abs=1e-12)
        # The same with a_hi = 0.6: 0.6 − (0.6 + 0.8)·0.12 = 0.432 (a_hi, not 1, is the top).
        assert cap_of([3.0], [-0.8], [0.5], accel_max=0.6) == pytest.approx(0.432, abs=1e-12)
        # And with brake 0.3: 1 − 1.3·0.12 = 0.844 (brake scales the drop).
        assert cap_of([3.0], [-0.8], [0.5], brake=0.3) == pytest.approx(0.844, abs=1e-12)
        # horizon 6, hard end 1: urgency = (6 − 3)/5 = 0.6, k = 0.18, cap = 1 − 1.8·0.18 = 0.676.
        got = cap_of([3.0], [-0.8], [0.5], horizon_s=6.0, hard_max_s=1.0)
        assert got == pytest.approx(0.676, abs=1e-12)

    def test_the_weight_scales_the_drop(self):
        # Rule: k = w·deficit·urgency. τ̇ = −1, τ = 1 (deficit = urgency = 1): w = 0.25 gives
        # k = 0.25, cap = 1 − 1.8·0.25 = 0.55; w = 0 gives no restriction (1).
        assert cap_of([1.0], [-1.0], [0.25]) == pytest.approx(0.55, abs=1e-12)
        assert cap_of([1.0], [-1.0], [0.0]) == 1.0

    @pytest.mark.parametrize("tau_s", [4.5, 10.0, 1e9])
    def test_beyond_the_horizon_is_no_restriction(self, tau_s):
        # Rule: urgency = 0 for τ >= horizon (clipped at 0), so even τ̇ = −1 with w = 1 caps
        # at a_hi. An urgency without the lower clip would be negative there and *raise* the
        # cap above a_hi ((4 − 10)/2.5 = −2.4: cap 1 + 1.8·2.4).
        assert cap_of([tau_s], [-1.0], [1.0]) == 1.0

    def test_the_cap_is_the_minimum_over_the_objects(self):
        # Rule: min over objects. Object A: τ̇ = −1, τ = 3 (urgency 0.4), w = 1: k = 0.4, cap
        # 1 − 1.8·0.4 = 0.28. Object B: the middle case above, 0.784. Beyond the horizon, C: 1.
        # The min is 0.28 (a max would give 1, a mean of the k's 0.52).
        got = cap_of([3.0, 3.0, 9.0], [-1.0, -0.8, -1.0], [1.0, 0.5, 1.0])
        assert got == pytest.approx(0.28, abs=1e-12)

    @pytest.mark.parametrize("brake", [0.0, -0.5])
    def test_brake_zero_is_off(self, brake):
        # Rule: brake <= 0 is off: +inf (no cap at all, not even a_hi), even for an object
        # with deficit = urgency = w = 1.
        assert cap_of([1.0], [-1.0], [1.0], brake=brake) == math.inf

    def test_no_objects_is_no_cap(self):
        # Rule: +inf for no objects (the pipeline passes those on a collision course).
        assert cap_of([], [], []) == math.inf

    @pytest.mark.parametrize(
        ("tau_s", "rate"),
        [
            (-2.0, -1.0),  # receding: a receding object at constant speed also has τ̇ = −1
            (0.0, -1.0),  # blocked (τ = 0): no estimate, left to the hard constraint
            (np.inf, -1.0),  # not approaching
            (-np.inf, -1.0),
            (np.nan, -1.0),  # no estimate
            (1.0, np.nan),  # no τ̇
            (1.0, -np.inf),  # a τ̇ that overflowed
        ],
    )
    def test_non_approaching_objects_and_non_finite_rates_are_ignored(self, tau_s, rate):
        # Rule: only 0 < τ < inf with a finite τ̇ counts. Alone, such an object leaves no
        # object: +inf. Beside the middle case (0.784) it changes nothing. Without the τ > 0
        # test the receding object (urgency clip((4 + 2)/2.5) = 1, deficit 1, w = 1) would
        # cap at −0.8; a τ̇ of −inf counted would give deficit 1 and −0.8 too.
        assert cap_of([tau_s], [rate], [1.0]) == math.inf
        got = cap_of([tau_s, 3.0], [rate, -0.8], [1.0, 0.5])
        assert got == pytest.approx(0.784, abs=1e-12)


_TAU = st.floats(0.01, 20.0)
_RATE = st.floats(-5.0, 3.0)
_WEIGHT = st.floats(0.0, 1.0)
_STEP = st.floats(-1e-3, 1e-3)


@settings(max_examples=300, deadline=None)
@given(
    tau=_TAU,
    rate=_RATE,
    weight=_WEIGHT,
    d_tau=_STEP,
    d_rate=_STEP,
    brake=st.floats(0.05, 1.0),
    horizon=st.floats(2.0, 30.0),
    hard_max=st.floats(0.0, 1.9),
    accel_max=st.floats(0.1, 1.0),
)
def test_the_cap_is_continuous_in_tau_and_its_rate(
    tau, rate, weight, d_tau, d_rate, brake, horizon, hard_max, accel_max
):
    # Rule: the cap is continuous in (τ, τ̇): deficit is (1/0.5)-Lipschitz in τ̇ and urgency
    # (1/span)-Lipschitz in τ, both in [0, 1], so with k = w·deficit·urgency
    #   |Δcap| <= (a_hi + brake)·w·(|Δτ̇|/0.5 + |Δτ|/span).
    # An on/off test of τ̇ >= −0.5 (full brake or nothing) jumps by a_hi + brake at −0.5 and
    # breaks this for τ̇ within 1e-3 of it. τ stays > 0 (τ <= 0 is not approaching: +inf).
    kwargs = {"brake": brake, "horizon_s": horizon, "hard_max_s": hard_max, "accel_max": accel_max}
    here = cap_of([tau], [rate], [weight], **kwargs)
    near = cap_of([tau + d_tau], [rate + d_rate], [weight], **kwargs)
    span = horizon - hard_max
    bound = (accel_max + brake) * weight * (abs(d_rate) / 0.5 + abs(d_tau) / span)
    assert abs(near - here) <= bound + 1e-12
    assert -brake - 1e-12 <= here <= accel_max


@settings(max_examples=300, deadline=None)
@given(
    tau=_TAU,
    rate=_RATE,
    weight=_WEIGHT,
    nearer=st.floats(0.0, 10.0),
    faster=st.floats(0.0, 3.0),
    heavier=st.floats(0.0, 1.0),
    other=st.tuples(_TAU, _RATE, _WEIGHT),
)
def test_the_cap_is_monotone(tau, rate, weight, nearer, faster, heavier, other):
    # Rule: deficit falls with τ̇, urgency falls with τ and k rises with w, and the cap falls
    # with k: a more negative τ̇, a smaller (still positive) τ or a larger w never raises
    # the cap, alone or beside another object. A sign error in either clip argument, or an
    # urgency rising with τ, breaks it.
    tau2 = max(tau - nearer, 0.01)
    rate2 = rate - faster
    weight2 = min(weight + heavier, 1.0)
    for extra in ([], [other]):
        taus = [t for t, _, _ in extra]
        rates = [r for _, r, _ in extra]
        weights = [w for _, _, w in extra]
        base = cap_of([tau, *taus], [rate, *rates], [weight, *weights])
        worse = cap_of([tau2, *taus], [rate2, *rates], [weight2, *weights])
        assert worse <= base
        assert cap_of([tau2, *taus], [rate, *rates], [weight, *weights]) <= base
        assert cap_of([tau, *taus], [rate2, *rates], [weight, *weights]) <= base


# run_pipeline ----------------------------------------------------------------------------------

DT_S = 0.1


def render_box(
    width: int, height: int, depth_m: float, *, centre_m: float = 0.0, half_width_m: float = 0.5
) -> np.ndarray:
    """Label 1: a frontal box 1.2 m tall standing on the ground at `depth_m` (the camera 1 m
    above it, as by default), pinhole camera with a 90° field of view (fx = width/2),
    pixel-centre coverage. Its image height is fx·1.2/Z: the scale grows as 1/Z, and its
    bottom edge gives the depth where it stands (the braking share: 1 for a static box)."""
    fx = width / 2.0
    labels = np.zeros((height, width), dtype=np.uint16)
    rows_c = np.arange(height) + 0.5 - height / 2.0  # below the horizon > 0
    cols_c = np.arange(width) + 0.5
    rows = (rows_c >= -fx * 0.2 / depth_m) & (rows_c <= fx * 1.0 / depth_m)
    left = width / 2.0 - fx * (centre_m + half_width_m) / depth_m
    right = width / 2.0 - fx * (centre_m - half_width_m) / depth_m
    cols = (cols_c >= left) & (cols_c <= right)
    labels[np.ix_(rows, cols)] = 1
    return labels


def frame(labels: np.ndarray, k: int, *, speed_mps: float, desired_accel: float = 1.0) -> Frame:
    depth = np.where(labels > 0, 5.0, np.inf).astype(np.float32)  # not read by the pipeline
    return Frame(
        labels=labels,
        depth_m=depth,
        t_s=k * DT_S,
        dt_s=DT_S,
        desired_accel=desired_accel,
        speed_mps=speed_mps,
    )


@pytest.mark.parametrize("a_min", [-1.0, -0.3])
def test_run_pipeline_brakes_harder_when_braking_is_not_adequate(a_min):
    # Rule (run_pipeline): the eq. 9 cap lowers the chosen command's accel to
    # max(a_min, min(accel, cap)). Scenario: the ego drives at 2 m/s toward a static box
    # straight ahead (constant bearing 0, so φ̇ = 0, m = 0 and the course weight w = 1), from
    # 12 m to 3.4 m: τ = Z/2 falls from 6 s to 1.7 s with τ̇ = −1 (no braking: inadequate).
    # `course_cap: hard` so that the object's own finite potential caps nothing (a_hi) and the
    # only cap left is eq. 9's (with `all`, C_h(τ = 3 s) = −25/1.5 already brakes fully
    # inside the 4 s horizon). The frames are open loop (the speed is given), so both runs
    # see the same τ and τ̇; each frame's accel with brake 0.8 is the hand formula applied to
    # the accel with brake 0, and it is strictly lower on the frames inside the horizon with
    # τ̇ < −0.5. With a_min = −0.3 the cap (down to −0.8 near the hard range) falls below
    # a_min on the last frames, and the accel stops at a_min (the command stays inside
    # [a_min, a_max]). A cap applied to nothing, to a_max only before sd_control, with the
    # wrong sign or without the a_min floor would break one of these.
    width, height = 320, 240
    base = (
        Params()
        .replace("control.course_cap", "hard")
        .replace("control.tau_rate_horizon_s", HORIZON_S)
        .replace("control.accel_shape.range_min", a_min)
    )
    runs = {}
    for brake in (0.0, BRAKE):
        params = base.replace("control.tau_rate_brake", brake)
        state = initial_state()
        outs = []
        for k in range(44):
            depth_m = 12.0 - 2.0 * DT_S * k
            out = run_pipeline(
                frame(render_box(width, height, depth_m), k, speed_mps=2.0),
                params,
                state,
                full=False,
            )
            state = out.state
            outs.append(out)
        runs[brake] = outs
    a_lo = base.control.accel_shape.range_min
    a_hi = base.control.accel_shape.range_max
    hard_max = base.hard.range_max
    lowered = floored = 0
    for off, on in zip(runs[0.0], runs[BRAKE], strict=True):
        assert on.tau_s.tobytes() == off.tau_s.tobytes()
        assert on.tau_rate.tobytes() == off.tau_rate.tobytes()
        assert on.command.column == off.command.column  # the cap acts after the choice
        tau, rate = float(off.tau_s[1]), float(off.tau_rate[1])
        cap = math.inf
        if off.on_course[1] and 0.0 < tau < math.inf:
            deficit = min(max((-0.5 - rate) / 0.5, 0.0), 1.0)
            urgency = min(max((HORIZON_S - tau) / (HORIZON_S - hard_max), 0.0), 1.0)
            cap = a_hi - (a_hi + BRAKE) * deficit * urgency
        expected = max(a_lo, min(off.command.accel, cap))
        assert on.command.accel == pytest.approx(expected, abs=1e-12)
        assert on.command.accel >= a_lo
        floored += cap < a_lo - 1e-3
        if on.command.accel < off.command.accel - 1e-3:
            lowered += 1
            assert off.on_course[1] and hard_max < tau < HORIZON_S and rate < -0.5
    # The approach ends with τ ≈ 1.7 s and the τ fit tracks Z/v there.
    last = runs[0.0][-1]
    assert last.tau_s[1] == pytest.approx((12.0 - 2.0 * DT_S * 43) / 2.0, rel=0.1)
    assert last.command.accel > 0.9  # with brake 0 the ego drives on (steering around)
    assert runs[BRAKE][-1].command.accel < 0.0  # with brake 0.8 it brakes
    assert lowered >= 10
    if a_min > -BRAKE:
        assert floored >= 2


# Issue 11 item 4: τ < 0 never lowers the potential or the allowed acceleration.

_W, _H = 160, 120


@settings(max_examples=20, deadline=None)
@given(
    ego_mps=st.floats(0.0, 2.0),
    recede_mps=st.floats(1.5, 3.0),
    start_m=st.floats(2.5, 4.0),
    centre_m=st.floats(-0.5, 0.5),
    brake=st.sampled_from([0.0, BRAKE]),
    cap=st.sampled_from(["all", "hard"]),
)
def test_a_receding_object_costs_nothing(ego_mps, recede_mps, start_m, centre_m, brake, cap):
    # Rule (run_pipeline, docs/conventions.md): a receding object (τ < 0) enters C_h as
    # τ = +inf: potential C_h(+inf) (what label 0, "nothing", has) with rate 0, no hazard, not
    # on a collision course, and so the control set, the chosen column and the command's accel
    # are those of the same frames without the object, with eq. 9 on or off. The object drives
    # away from the ego faster than the ego drives (its scale shrinks), so τ = Z/(v_ego −
    # v_obj) < 0 and, at constant speeds, τ̇ = −1: without the τ > 0 tests eq. 9 would brake.
    # C_h(τ = −2 s) = −25/2 (the report's formula) would drop a_max to about tanh(0.4·(−6.5)).
    params = Params().replace("control.tau_rate_brake", brake).replace("control.course_cap", cap)
    with_object = without = initial_state()
    receding = 0
    for k in range(8):
        depth_m = start_m + recede_mps * DT_S * k
        labels = render_box(_W, _H, depth_m, centre_m=centre_m)
        out = run_pipeline(frame(labels, k, speed_mps=ego_mps), params, with_object, full=False)
        free = run_pipeline(
            frame(np.zeros_like(labels), k, speed_mps=ego_mps), params, without, full=False
        )
        with_object, without = out.state, free.state
        if not out.tau_s[1] < 0.0:
            continue  # the first frame is blocked (τ = 0, first seen): not receding
        receding += 1
        assert out.hard_potential[1] == out.hard_potential[0] == free.hard_potential[0]
        assert out.hard_rate[1] == 0.0
        assert not out.on_course[1]
        assert np.all(out.control_set.eroded_potential >= free.control_set.eroded_potential)
        assert np.all(out.control_set.a_max >= free.control_set.a_max)
        assert out.command.accel >= free.command.accel
    assert receding >= 4
