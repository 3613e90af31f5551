"""The collision-course test on objects whose answers follow from the geometry by hand.

`course_weight` is 1 for |c| <= margin·(1 − COURSE_SOFTNESS), 0 for |c| >= margin·(1 +
COURSE_SOFTNESS), linear between, and 0 for objects that are not approaching or when the
margin is 0, with c the closest approach of the object's relative path in its half-widths;
`on_collision_course` is weight > 0. No value is asserted exactly at a boundary.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from isp_studio.isp.camera import PinholeCamera
from isp_studio.isp.course import (
    COURSE_SOFTNESS,
    band_centroids,
    bearing_rate,
    closest_approach_ratio,
    course_weight,
    current_bearing_rate,
    miss_ratio,
    on_collision_course,
)


def test_centroid_and_half_width_of_a_run():
    camera = PinholeCamera.from_hfov(20, 4, 90.0)  # fx = 10, cx = 10
    band = np.zeros((2, 20), dtype=np.uint16)
    band[:, 2:6] = 3  # columns 2..5: centre 3.5, width 4
    u, a = band_centroids(band, labels=4, camera=camera)
    assert u[3] == pytest.approx((10 - (3.5 + 0.5)) / 10)
    assert a[3] == pytest.approx(4 / 20)
    assert np.isnan(u[1]) and np.isnan(u[0])


def test_bearing_rate_is_the_slope_and_crosses_the_seam():
    dt = 0.1
    line = 0.02 * np.arange(5)[:, None]  # 0.2 rad/s
    assert bearing_rate(line, dt)[0] == pytest.approx(0.2)
    seam = np.angle(np.exp(1j * (np.pi - 0.01 + 0.01 * np.arange(5))))[:, None]
    assert bearing_rate(seam, dt)[0] == pytest.approx(0.1)
    gap = np.array([[0.0], [np.nan], [0.04]])
    assert bearing_rate(gap, dt)[0] == pytest.approx(0.2)
    assert np.isnan(bearing_rate(np.array([[0.0], [np.nan]]), dt)[0])


def straight_line_history(lateral_m, lateral_mps, depth_m, closing_mps, *, heading, frames, dt):
    """(frames, 1) world bearings of an object moving at a constant velocity relative to the
    ego, (lateral, depth) now in the axes of the current heading, and its true φ̇ now."""
    ages = (frames - 1 - np.arange(frames)) * dt
    lateral = lateral_m - lateral_mps * ages
    depth = depth_m + closing_mps * ages
    history = (np.arctan2(lateral, depth) + heading)[:, None]
    u = lateral_m / depth_m
    u_dot = (lateral_mps * depth_m + lateral_m * closing_mps) / depth_m**2
    return history, u_dot / (1 + u * u)


@settings(max_examples=300, deadline=None)
@given(
    lateral_m=st.floats(-6.0, 6.0),
    lateral_mps=st.floats(-3.0, 3.0),
    depth_m=st.floats(2.0, 30.0),
    closing_mps=st.floats(0.2, 8.0),
    heading=st.floats(-10.0, 10.0),
    frames=st.integers(2, 15),
)
def test_the_current_bearing_rate_is_exact_for_a_constant_relative_velocity(
    lateral_m, lateral_mps, depth_m, closing_mps, heading, frames
):
    # Rule (current_bearing_rate): q_j = u_j·(1 + age_j/τ) is linear in time when the object
    # moves at a constant velocity relative to the ego, so its slope plus u/τ is u̇ now, for
    # any window length and heading (τ = depth/closing, along the current axis).
    dt = 1 / 30
    history, true_rate = straight_line_history(
        lateral_m, lateral_mps, depth_m, closing_mps, heading=heading, frames=frames, dt=dt
    )
    tau = np.array([depth_m / closing_mps])
    got = current_bearing_rate(history, heading, tau, dt)[0]
    assert got == pytest.approx(true_rate, rel=1e-7, abs=1e-9)


def test_the_plain_slope_lags_an_object_closing_in_and_the_current_rate_does_not():
    # A person 3 m beside the path at 8 m, standing, the ego at 2 m/s (τ = 4 s), 15 frames at
    # 30 Hz: φ̇ = u/τ·1/(1 + u²) now, growing as the ego nears. The slope of the bearings is
    # the rate 7 frames ago, when the depth was 8.47 m: by hand, L·v/(L² + Z²) there
    # = 6/80.7 = 0.0743 rad/s against 0.0822 now (10 % short; a quadratic in time, so the
    # middle's value is not exact either, within 0.5 %).
    dt = 1 / 30
    history, true_rate = straight_line_history(3.0, 0.0, 8.0, 2.0, heading=0.0, frames=15, dt=dt)
    assert true_rate == pytest.approx(3.0 * 2.0 / (3.0**2 + 8.0**2))
    lagging = bearing_rate(history, dt)[0]
    assert lagging == pytest.approx(6.0 / (9.0 + (8.0 + 2.0 * 7 * dt) ** 2), rel=5e-3)
    assert lagging < 0.92 * true_rate
    assert current_bearing_rate(history, 0.0, np.array([4.0]), dt)[0] == pytest.approx(
        true_rate, rel=1e-9
    )


def test_the_current_bearing_rate_takes_the_heading_and_the_seam():
    # Bearings near ±π: the same motion as straight ahead, turned by π - 0.07 (crossing the
    # seam), gives the same rate; a heading off by a quarter turn puts every sample on the
    # image's side (cos < MIN_AXIS_COS): no rate.
    dt = 0.1
    ahead, true_rate = straight_line_history(0.5, 0.3, 6.0, 2.0, heading=0.0, frames=6, dt=dt)
    turned = np.angle(np.exp(1j * (ahead + np.pi - 0.07)))
    assert (turned > 3.0).any() and (turned < -3.0).any()  # across the seam
    tau = np.array([3.0])
    assert current_bearing_rate(turned, np.pi - 0.07, tau, dt)[0] == pytest.approx(true_rate)
    assert np.isnan(current_bearing_rate(ahead, np.pi / 2, tau, dt)[0])


@pytest.mark.parametrize("tau_s", [0.0, -2.0, np.inf, np.nan])
def test_the_current_bearing_rate_needs_an_approaching_object(tau_s):
    # Rule: only 0 < τ < inf has a depth ratio 1 + age/τ; the rest is not on course anyway.
    history, _ = straight_line_history(1.0, 0.0, 8.0, 2.0, heading=0.0, frames=5, dt=0.1)
    assert np.isnan(current_bearing_rate(history, 0.0, np.array([tau_s]), 0.1)[0])


def test_the_current_bearing_rate_needs_the_newest_sample_and_two_in_all():
    # Rule: NaN where the newest sample is missing or only one is usable; gaps are skipped
    # (a gap leaves the constant-velocity fit exact).
    history, true_rate = straight_line_history(1.0, -0.5, 8.0, 2.0, heading=0.0, frames=5, dt=0.1)
    tau = np.array([4.0])
    gap = history.copy()
    gap[1:3] = np.nan
    assert current_bearing_rate(gap, 0.0, tau, 0.1)[0] == pytest.approx(true_rate)
    newest = history.copy()
    newest[-1] = np.nan
    assert np.isnan(current_bearing_rate(newest, 0.0, tau, 0.1)[0])
    single = np.full_like(history, np.nan)
    single[-1] = history[-1]
    assert np.isnan(current_bearing_rate(single, 0.0, tau, 0.1)[0])


def object_at(lateral_m, lateral_speed_mps, *, depth_m=8.0, closing_mps=4.0, radius_m=0.3):
    """(τ, u, a, φ̇) of an object `lateral_m` beside the path at `depth_m`, as (1,) arrays."""
    u = lateral_m / depth_m
    # d/dt (L/Z) = (L̇·Z − L·Ż)/Z², Ż = −closing; then φ̇ = u̇/(1 + u²).
    u_dot = (lateral_speed_mps * depth_m + lateral_m * closing_mps) / depth_m**2
    return tuple(
        np.array([x]) for x in (depth_m / closing_mps, u, radius_m / depth_m, u_dot / (1 + u * u))
    )


@pytest.mark.parametrize(
    ("lateral_m", "lateral_speed_mps", "expected"),
    [
        (1.0, 0.0, 1.0 / 0.3),  # static, 1 m beside the path: passes 3.3 half-widths off
        (2.0, -1.0, 0.0),  # crossing: reaches the path exactly at contact
        (0.0, 0.0, 0.0),  # straight ahead
    ],
)
def test_miss_ratio_predicts_the_offset_at_contact(lateral_m, lateral_speed_mps, expected):
    # Depth 8 m closing at 4 m/s: τ = 2 s. An object of radius 0.3 m.
    m = miss_ratio(*object_at(lateral_m, lateral_speed_mps))
    assert m[0] == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize(
    ("lateral_m", "lateral_speed_mps", "closest_m"),
    [
        (1.0, 0.0, 1.0),  # static, 1 m beside the path: passes 1 m off, c = m
        (2.0, -1.0, 0.0),  # reaches the path exactly at contact: c = m = 0
        # From (2, 8) m at (−2, −4) m/s: the line's distance to the ego is
        # |2·(−4) − 8·(−2)|/√(2² + 4²) = 8/√20 m; level with the ego it is 2 m on the other
        # side (m = −2/0.3), and c has m's sign.
        (2.0, -2.0, -8.0 / 20**0.5),
        (-2.0, 2.0, 8.0 / 20**0.5),  # the mirror image: same distance, other side
        (0.0, 1.0, 8.0 / 17**0.5),  # from the axis outward at (1, −4): 8·1/√17
    ],
)
def test_closest_approach_is_the_distance_of_the_relative_path(
    lateral_m, lateral_speed_mps, closest_m
):
    # Rule (closest_approach_ratio): c = m/√(1 + (a·m − u)²), the distance of the object's
    # straight relative path from the ego in its half-widths (0.3 m), signed like the miss m.
    # The crossing rows (2, −2) and (0, 1) have |m| = 2/0.3 (level with the ego
    # they are 2 m off) but come nearer on the way: a rule of m alone would pass them at 6.7
    # half-widths instead of 6.0 and 6.5.
    args = object_at(lateral_m, lateral_speed_mps)
    c = closest_approach_ratio(*args)
    assert c[0] == pytest.approx(closest_m / 0.3, abs=1e-12)
    assert abs(c[0]) <= abs(miss_ratio(*args)[0]) + 1e-12


def test_closest_approach_is_nan_where_the_miss_is():
    # Rule: no closest approach where there is no miss ratio (not approaching, not measured).
    tau = np.array([-2.0, 2.0, 2.0])
    u = np.array([0.0, np.nan, 0.1])
    a = np.array([0.5, 0.5, 0.5])
    rate = np.array([0.0, 0.0, np.nan])
    assert np.isnan(closest_approach_ratio(tau, u, a, rate)).all()


def test_approaching_objects_that_will_be_in_the_path_at_contact_are_on_course():
    # Rule (course_weight / on_collision_course): on course iff approaching and the weight
    # is > 0, i.e. |m| < margin·(1 + COURSE_SOFTNESS); objects already in the path count
    # too (the old "outside the path now, |u/a| >= margin" condition is gone). A crosser
    # (m = 0 at u = 0.25): weight 1. A static object beside the path (m = u/a = 3.33 >=
    # 2·1.25 = 2.5): 0. One straight ahead (u = 0, m = 0): weight 1, on course (the old rule
    # left it to the field). One blocked (τ = 0: no estimate): 0. Margin 0 is off.
    tau = np.array([2.0, 2.0, 2.0, 0.0])
    u = np.array([0.25, 0.125, 0.0, 0.25])
    a = np.array([0.0375, 0.0375, 0.0375, 0.0375])
    rate = np.array([0.0, 0.125 / 2.0 / (1 + 0.125**2), 0.0, np.nan])
    assert course_weight(tau, u, a, rate, margin=2.0).tolist() == [1.0, 0.0, 1.0, 0.0]
    assert on_collision_course(tau, u, a, rate, margin=2.0).tolist() == [True, False, True, False]
    assert not on_collision_course(tau, u, a, rate, margin=0.0).any()
    assert course_weight(tau, u, a, rate, margin=0.0).tolist() == [0.0] * 4


def test_course_softness_is_a_quarter_of_the_margin():
    # The constant the rules below are written with; a change of it is a change of rule.
    assert COURSE_SOFTNESS == 0.25


# a = 0.5, τ = 2, static objects (u̇ = u/τ) at u = a·m: their closest approach c = m.
_TAU, _A = 2.0, 0.5


def weight_at(miss: list[float], margin: float) -> np.ndarray:
    """course_weight of static objects (a = 0.5, τ = 2) whose closest approach is `miss`."""
    n = len(miss)
    u = _A * np.array(miss, dtype=np.float64)
    args = (np.full(n, _TAU), u, np.full(n, _A), u / _TAU / (1.0 + u * u))
    assert closest_approach_ratio(*args) == pytest.approx(miss, abs=1e-12)
    return course_weight(*args, margin=margin)


def test_course_weight_is_one_inside_and_zero_outside_the_soft_band():
    # Rule: margin 2 → lo = 2·0.75 = 1.5, hi = 2·1.25 = 2.5. |m| <= lo: 1; |m| >= hi: 0,
    # either sign of m (the miss to the left or to the right). Clear of both ends.
    assert weight_at([0.0, 1.0, -1.0, 1.25], 2.0).tolist() == [1.0] * 4
    assert weight_at([3.0, -3.0, 2.75, 40.0], 2.0).tolist() == [0.0] * 4


def test_course_weight_is_linear_between_the_ends():
    # Rule: w = (hi − |m|)/(hi − lo) in between. Margin 2 (lo 1.5, hi 2.5): m = 2 → 0.5,
    # m = −2.25 → 0.25, m = 1.75 → 0.75. Margin 1.6 (lo 1.2, hi 2.0): m = 1.5 →
    # (2.0 − 1.5)/0.8 = 0.625. A hard step at the margin would give 1 or 0; a band centred
    # elsewhere (e.g. [margin, 1.5·margin]) would give 1 at m = 2, margin 2.
    assert weight_at([2.0, -2.25, 1.75], 2.0) == pytest.approx([0.5, 0.25, 0.75], abs=1e-12)
    assert weight_at([1.5, -1.5], 1.6) == pytest.approx([0.625, 0.625], abs=1e-12)
    # on_collision_course is weight > 0: on course inside the band, off beyond it.
    n = 3
    u = _A * np.array([2.25, 2.45, 2.6])
    rate = u / _TAU / (1.0 + u * u)
    on = on_collision_course(np.full(n, _TAU), u, np.full(n, _A), rate, margin=2.0)
    assert on.tolist() == [True, True, False]


def test_margin_zero_puts_nothing_on_course():
    # Rule: margin 0 is off: weight 0 everywhere, even for m = 0 (the band formula would give
    # w = clip((0 − 0)/0) = NaN there, and a RuntimeWarning, an error under pytest's filter).
    assert weight_at([0.0, 1.0], 0.0).tolist() == [0.0, 0.0]


@pytest.mark.parametrize(
    ("tau_s", "u", "a", "rate"),
    [
        (-2.0, 0.0, 0.5, 0.0),  # receding: m = 0 by the formula, yet no contact
        (0.0, 0.0, 0.5, 0.0),  # blocked: no estimate
        (np.inf, 0.0, 0.5, 0.0),  # not approaching
        (np.nan, 0.0, 0.5, 0.0),
        (2.0, 0.0, 0.5, np.nan),  # no bearing rate (absent now)
        (2.0, np.nan, 0.5, 0.0),  # absent from the band
        (2.0, 0.0, 0.0, 0.0),  # no width
    ],
)
def test_objects_not_approaching_or_not_measured_weigh_zero(tau_s, u, a, rate):
    # Rule: weight 0 where the miss ratio is undefined (only 0 < τ < inf, a > 0 and finite
    # inputs have one). Each row would be weight 1 (m = 0) if it were measured.
    args = (np.array([tau_s]), np.array([u]), np.array([a]), np.array([rate]))
    assert course_weight(*args, margin=2.0).tolist() == [0.0]
    assert not on_collision_course(*args, margin=2.0)[0]


_MARGIN = st.floats(0.05, 20.0)


@settings(max_examples=300, deadline=None)
@given(
    tau=st.floats(0.01, 50.0),
    u=st.floats(-3.0, 3.0),
    a=st.floats(0.001, 1.0),
    rate=st.floats(-5.0, 5.0),
    d_rate=st.floats(-1e-4, 1e-4),
    other=st.floats(-5.0, 5.0),
    margin=_MARGIN,
)
def test_course_weight_is_continuous_and_monotone_in_the_miss(
    tau, u, a, rate, d_rate, other, margin
):
    # Rules: w is (1/(hi − lo))-Lipschitz in |c| with hi − lo = 2·0.25·margin, so a tiny
    # change of c moves w by at most |Δc|/(0.5·margin); and w never rises with |c|. Three
    # objects of one τ, u, a with bearing rates rate, rate + d_rate (a tiny change) and
    # other (any), so three closest approaches c of the library's own rounding. A hard
    # threshold breaks the first (a jump of 1 across the margin), a weight rising with |c|
    # (or read from the signed c) the second.
    n = 3
    args = (np.full(n, tau), np.full(n, u), np.full(n, a), np.array([rate, rate + d_rate, other]))
    miss = np.abs(closest_approach_ratio(*args))
    w = course_weight(*args, margin=margin)
    assert np.all((w >= 0.0) & (w <= 1.0))
    bound = abs(miss[1] - miss[0]) / (2.0 * COURSE_SOFTNESS * margin)
    assert abs(w[1] - w[0]) <= bound * (1.0 + 1e-9) + 1e-15
    order = np.argsort(miss, kind="stable")
    assert np.all(np.diff(w[order]) <= 0.0)
