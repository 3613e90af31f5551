"""Algorithms 1 and 2 on tiny fields whose answers are worked out by hand."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from isp_studio.isp.camera import PinholeCamera
from isp_studio.isp.control import (
    band_rows,
    control_set,
    erode_profile,
    erosion_width_px,
    reduce_band,
    sd_control,
    yaw_decay_weights,
)
from isp_studio.isp.transforms import ShapeParams

NEG = -np.inf
ACCEL = ShapeParams(translation=0.0, range_min=-1.0, range_max=1.0, alpha=1.0, beta=1.0)
SOFT = ShapeParams(translation=0.0, range_min=-50.0, range_max=50.0, alpha=0.2, beta=1.0)


def decide(
    field: np.ndarray,
    *,
    theta_d: float = 0.0,
    a_d: float = 0.0,
    inertia: float = 0.0,
    erosion_px: int = 1,
    control_set_gain: float = 0.0,
    k_p: float = 1.0,
    guidance_gain: float = 1.0,
):
    """Run both algorithms on a whole (H, W) field used as the band."""
    height, width = field.shape
    camera = PinholeCamera.from_hfov(width, height, 90.0)
    cset = control_set(
        field,
        np.zeros_like(field),
        k_p=k_p,
        k_d=0.0,
        accel_shape=ACCEL,
        erosion_width_px=erosion_px,
    )
    decision = sd_control(
        cset,
        camera=camera,
        desired_bearing_rad=theta_d,
        desired_accel=a_d,
        soft_shape=SOFT,
        guidance_gain=guidance_gain,
        control_set_gain=control_set_gain,
        inertia=inertia,
    )
    return camera, cset, decision


class TestBandRows:
    def test_480_rows_band_of_24_centred_on_three_quarters(self):
        assert band_rows(480, horizon_frac=0.75, band_height_frac=0.05) == slice(348, 372)
        assert band_rows(480, horizon_frac=0.5, band_height_frac=0.05) == slice(228, 252)

    def test_at_least_one_row(self):
        assert band_rows(20, horizon_frac=0.5, band_height_frac=0.0) == slice(10, 11)

    @pytest.mark.parametrize("horizon", [0.0, 1.0])
    def test_always_inside_the_image(self, horizon):
        rows = band_rows(100, horizon_frac=horizon, band_height_frac=0.3)
        assert 0 <= rows.start < rows.stop <= 100
        assert rows.stop - rows.start == 30

    def test_erosion_width_is_odd(self):
        assert erosion_width_px(640, erosion_width_frac=0.10) == 65
        assert erosion_width_px(20, erosion_width_frac=0.0) == 1


class TestReduceAndErode:
    def test_min_reduce_keeps_the_rate_of_the_same_pixel(self):
        band = np.array([[0.0, -1.0, -3.0], [-2.0, NEG, -0.5]])
        rate = np.array([[1.0, 2.0, 3.0], [4.0, 0.0, 6.0]])
        p, r = reduce_band(band, rate, how="min")
        assert p.tolist() == [-2.0, NEG, -3.0]
        assert r.tolist() == [4.0, 0.0, 3.0]

    def test_mean_reduce_keeps_minus_inf_with_zero_rate(self):
        band = np.array([[0.0, -1.0], [-2.0, NEG]])
        rate = np.array([[1.0, 2.0], [3.0, 0.0]])
        p, r = reduce_band(band, rate, how="mean")
        assert p.tolist() == [-1.0, NEG]
        assert r.tolist() == [2.0, 0.0]

    def test_erosion_widens_a_hazard_and_pairs_rates(self):
        p = np.array([0.0, 0.0, -1.0, 0.0, 0.0])
        r = np.array([10.0, 20.0, 30.0, 40.0, 50.0])
        ep, er = erode_profile(p, r, width_px=3)
        assert ep.tolist() == [0.0, -1.0, -1.0, -1.0, 0.0]
        assert er.tolist() == [10.0, 30.0, 30.0, 30.0, 50.0]

    def test_erosion_takes_the_nearest_of_equal_minima(self):
        p = np.array([-1.0, 0.0, -1.0, -1.0])
        r = np.array([1.0, 2.0, 3.0, 4.0])
        ep, er = erode_profile(p, r, width_px=5)
        assert ep.tolist() == [-1.0, -1.0, -1.0, -1.0]
        # Column 0 and 2 are their own minima; column 1 has two at distance 1 (left wins),
        # column 3 is its own.
        assert er.tolist() == [1.0, 1.0, 3.0, 4.0]

    def test_blocked_edge_counts_outside_columns_as_minus_inf(self):
        p = np.zeros(5)
        ep, _ = erode_profile(p, np.zeros(5), width_px=3, edge="blocked")
        assert ep.tolist() == [NEG, 0.0, 0.0, 0.0, NEG]
        ep, _ = erode_profile(p, np.zeros(5), width_px=3, edge="open")
        assert ep.tolist() == [0.0] * 5

    @pytest.mark.parametrize("width", [0, 2, -1])
    def test_even_or_non_positive_width_raises(self, width):
        with pytest.raises(ValueError, match="odd"):
            erode_profile(np.zeros(4), np.zeros(4), width_px=width)


class TestControllerByHand:
    def test_block_in_columns_8_to_11_is_avoided_with_the_erosion_margin(self):
        field = np.zeros((20, 20))
        field[:, 8:12] = NEG
        camera = PinholeCamera.from_hfov(20, 20, 90.0)
        # θ_d a little left of centre: the bearing of column 9.
        theta_d = float(camera.column_bearing(9))
        _, cset, decision = decide(field, theta_d=theta_d, erosion_px=5)
        # Erosion of 5 columns (k = 2) widens the block to columns 6..13.
        assert np.isneginf(cset.eroded_potential).tolist() == [6 <= c <= 13 for c in range(20)]
        # Column 5 is 4 columns from the desired column 9, column 14 is 5 away: 5 wins.
        assert decision.command.column == 5
        assert decision.command.steer_rad == pytest.approx(camera.column_bearing(5))
        assert not decision.command.blocked

    def test_free_field_with_straight_goal_steers_exactly_zero(self):
        _, cset, decision = decide(np.zeros((20, 20)), theta_d=0.0, a_d=0.3)
        assert decision.command.steer_rad == 0.0
        # With a centred Γ_u, a free column allows a_max = C_s(0) = 0 exactly.
        assert cset.a_max.tolist() == [0.0] * 20
        assert decision.command.accel == 0.0
        _, _, slower = decide(np.zeros((20, 20)), theta_d=0.0, a_d=-0.3)
        assert slower.command.accel == -0.3

    def test_free_field_steers_exactly_at_an_off_centre_goal(self):
        _, _, decision = decide(np.zeros((20, 20)), theta_d=0.123)
        assert decision.command.steer_rad == 0.123

    def test_all_minus_inf_is_blocked_and_brakes_fully(self):
        _, _, decision = decide(np.full((20, 20), NEG), a_d=1.0)
        assert decision.command.blocked
        assert decision.command.accel == -1.0
        assert decision.command.column == -1

    @pytest.mark.parametrize(
        ("a_d", "expected"),
        [(1.0, -math.tanh(1.0)), (-0.5, -math.tanh(1.0)), (-0.9, -0.9), (-2.0, -1.0)],
    )
    def test_accel_is_clamped_to_the_allowed_set(self, a_d, expected):
        # p = -2 everywhere: a_max = C_s(-2) = -1 + 2 / (1 + e^2) = -tanh(1).
        _, cset, decision = decide(np.full((20, 20), -2.0), a_d=a_d)
        assert cset.a_max == pytest.approx(np.full(20, -math.tanh(1.0)))
        assert decision.command.accel == pytest.approx(expected)

    def test_minus_inf_column_allows_only_full_brake_even_with_zero_gain(self):
        field = np.zeros((4, 6))
        field[:, 0] = NEG
        _, cset, _ = decide(field, k_p=0.0)
        assert cset.a_max[0] == -1.0
        assert not np.isnan(cset.a_max).any()

    def test_inertia_ties_go_to_the_desired_column(self):
        # Without guidance the best column is 2 (p = 0), but column 7 (p = -0.2) is within
        # inertia 0.25 and is the desired one, so it wins.
        field = np.full((4, 10), -1.0)
        field[:, 2] = 0.0
        field[:, 7] = -0.2
        camera = PinholeCamera.from_hfov(10, 4, 90.0)
        theta_d = float(camera.column_bearing(7))
        _, _, decision = decide(field, theta_d=theta_d, inertia=0.25, guidance_gain=0.0)
        assert decision.tied.tolist() == [c in (2, 7) for c in range(10)]
        assert decision.command.column == 7
        assert decision.command.steer_rad == theta_d
        _, _, strict = decide(field, theta_d=theta_d, inertia=0.1, guidance_gain=0.0)
        assert strict.command.column == 2

    @pytest.mark.parametrize(
        ("hfov_deg", "width", "offset_rad", "in_view"),
        [
            (170.0, 2, 0.0136, False),  # 85.78°: beyond the 85° edge (was "in view": 160°)
            (170.0, 2, -1e-9, True),  # just inside the left edge
            (90.0, 8, 1e-6, False),  # just beyond 45° (the old test said in view to 45.045°)
            (90.0, 8, -1e-6, True),
        ],
    )
    def test_theta_d_is_in_view_up_to_the_image_edge_not_beyond(
        self, hfov_deg, width, offset_rad, in_view
    ):
        # Rule: θ_d steers directly only when it lies between the bearings of the image edges
        # (columns -0.5 and W - 0.5); beyond them the steer is a column's bearing, so it can
        # never leave (-90°, 90°). On a free field column 0 is tied and nearest θ_d.
        camera = PinholeCamera.from_hfov(width, 1, hfov_deg)
        edge = float(camera.column_bearing(-0.5))
        assert edge == pytest.approx(math.radians(hfov_deg / 2), abs=1e-12)
        theta_d = edge + offset_rad
        cset = control_set(
            np.zeros((1, width)), np.zeros((1, width)), k_p=1.0, k_d=0.0, accel_shape=ACCEL
        )
        decision = sd_control(
            cset,
            camera=camera,
            desired_bearing_rad=theta_d,
            desired_accel=0.0,
            soft_shape=SOFT,
            guidance_gain=1.0,
            control_set_gain=0.0,
            inertia=0.0,
        )
        assert decision.command.column == 0
        expected = theta_d if in_view else float(camera.column_bearing(0))
        assert decision.command.steer_rad == expected
        assert abs(decision.command.steer_rad) < math.pi / 2

    def test_control_set_bias_prefers_columns_that_allow_more_speed(self):
        field = np.full((4, 10), -20.0)
        field[:, 0] = -1.0
        _, _, without = decide(field, control_set_gain=0.0)
        _, _, with_bias = decide(field, control_set_gain=20.0)
        assert without.command.column != 0
        assert with_bias.command.column == 0

    def test_goal_behind_steers_to_the_nearest_edge_column(self):
        camera, _, decision = decide(np.zeros((4, 10)), theta_d=3.0)
        assert decision.command.column == 0
        assert decision.command.steer_rad == pytest.approx(camera.column_bearing(0))


def test_yaw_decay_weights_are_positive_and_one_at_centre():
    bearings = np.radians([45.0, 0.0, -10.0])
    w = yaw_decay_weights(bearings, decay_left=0.99, decay_right=0.9)
    assert w == pytest.approx([0.99**45, 1.0, 0.9**10])


@settings(max_examples=60, deadline=None)
@given(
    hnp.arrays(
        np.float64,
        st.tuples(st.integers(1, 6), st.integers(2, 24)),
        elements=st.one_of(st.floats(-1e6, 0.0), st.just(-np.inf)),
    ),
    st.floats(-3.0, 3.0),
    st.floats(-2.0, 2.0),
)
def test_the_chosen_column_is_never_minus_inf_and_nothing_is_nan(field, theta_d, a_d):
    _, cset, decision = decide(field, theta_d=theta_d, a_d=a_d, erosion_px=3, inertia=0.5)
    command = decision.command
    assert not np.isnan(cset.a_max).any()
    assert not np.isnan(decision.h_profile).any()
    assert math.isfinite(command.steer_rad) and math.isfinite(command.accel)
    assert -1.0 <= command.accel <= 1.0
    if np.isneginf(cset.eroded_potential).all():
        assert command.blocked and command.accel == -1.0
    else:
        assert np.isfinite(cset.eroded_potential[command.column])


class TestWidenHazards:
    def test_paints_each_hazard_over_its_columns_where_lower(self):
        from isp_studio.isp.control import Hazards, widen_hazards

        profile = np.array([0.0, 0.0, -1.0, 0.0, 0.0, 0.0])
        rate = np.array([0.0, 0.0, 0.5, 0.0, 0.0, 0.0])
        hazards = Hazards(
            potential=np.array([-2.0, NEG]),
            rate=np.array([0.25, 0.0]),
            first_col=np.array([1.0, 4.5]),
            last_col=np.array([2.0, 5.0]),
        )
        p, r = widen_hazards(profile, rate, hazards)
        assert p.tolist() == [0.0, -2.0, -2.0, 0.0, 0.0, NEG]
        assert r.tolist() == [0.0, 0.25, 0.25, 0.0, 0.0, 0.0]

    def test_weights_apply_to_the_painted_values(self):
        from isp_studio.isp.control import Hazards, widen_hazards

        hazards = Hazards(
            potential=np.array([-2.0]),
            rate=np.array([1.0]),
            first_col=np.array([0.0]),
            last_col=np.array([1.0]),
        )
        p, r = widen_hazards(
            np.zeros(3), np.zeros(3), hazards, column_weights=np.array([0.5, 1.0, 2.0])
        )
        assert p.tolist() == [-1.0, -2.0, 0.0]
        assert r.tolist() == [0.5, 1.0, 0.0]

    def test_no_hazards_is_the_identity(self):
        from isp_studio.isp.control import Hazards, widen_hazards

        empty = Hazards(np.empty(0), np.empty(0), np.empty(0), np.empty(0))
        p, r = widen_hazards(np.array([0.0, -1.0]), np.array([0.0, 1.0]), empty)
        assert p.tolist() == [0.0, -1.0] and r.tolist() == [0.0, 1.0]


def dense_widen_hazards(potential, rate, hazards, column_weights=None):
    """`widen_hazards` by its definition: an (N, W) table of painted values, argmin per column."""
    cols = np.arange(potential.shape[0], dtype=np.float64)
    covers = (cols >= hazards.first_col[:, None]) & (cols <= hazards.last_col[:, None])
    painted = np.where(covers, hazards.potential[:, None], np.inf)
    if column_weights is not None:
        painted = painted * column_weights
    source = np.argmin(painted, axis=0)
    lowest = painted[source, np.arange(potential.shape[0])]
    lower = lowest < potential
    rates = hazards.rate[source]
    if column_weights is not None:
        rates = rates * column_weights
    return (
        np.where(lower, lowest, potential).astype(potential.dtype, copy=False),
        np.where(lower, np.where(np.isneginf(lowest), 0.0, rates), rate).astype(
            rate.dtype, copy=False
        ),
    )


_HAZARD_VALUES = st.one_of(
    st.sampled_from([NEG, np.inf, np.nan, 0.0, -0.0, -1.0, -2.0, -1e-300, -1e30]),
    st.floats(-100.0, 0.0, width=32),
)
_COLUMN_ENDS = st.one_of(
    st.sampled_from([np.nan, NEG, np.inf]),
    st.floats(-5.0, 45.0),
    st.integers(-5, 45).map(float),
)


@settings(max_examples=300, deadline=None)
@given(data=st.data(), width=st.integers(1, 40), count=st.integers(1, 8))
def test_widen_hazards_equals_the_dense_table(data, width, count):
    """Bit for bit, ±0 and the first hazard on ties included, with and without weights."""
    from isp_studio.isp.control import Hazards, widen_hazards

    dtype = data.draw(st.sampled_from([np.float32, np.float64]))
    profile = data.draw(
        hnp.arrays(
            dtype,
            width,
            elements=st.one_of(
                st.sampled_from([NEG, 0.0, -0.0, -1.0]), st.floats(-50.0, 0.0, width=32)
            ),
        )
    )
    rate = data.draw(hnp.arrays(dtype, width, elements=st.floats(-5.0, 5.0, width=32)))
    hazards = Hazards(
        potential=data.draw(hnp.arrays(np.float64, count, elements=_HAZARD_VALUES)),
        rate=data.draw(hnp.arrays(np.float64, count, elements=st.floats(-5.0, 5.0))),
        first_col=data.draw(hnp.arrays(np.float64, count, elements=_COLUMN_ENDS)),
        last_col=data.draw(hnp.arrays(np.float64, count, elements=_COLUMN_ENDS)),
    )
    weights = data.draw(
        st.one_of(
            st.none(),
            hnp.arrays(np.float64, width, elements=st.floats(0.01, 1.0)),
            st.just(np.full(width, 0.5)),
        )
    )
    # A hazard below float32's range on a float32 profile overflows in the final cast, in both.
    with np.errstate(over="ignore"):
        expected = dense_widen_hazards(profile, rate, hazards, weights)
        actual = widen_hazards(profile, rate, hazards, column_weights=weights)
    for got, want in zip(actual, expected, strict=True):
        assert got.dtype == want.dtype
        assert got.tobytes() == want.tobytes(), (got, want)


def test_a_hazard_below_float32s_range_paints_minus_inf_with_rate_zero() -> None:
    from isp_studio.isp.control import Hazards, widen_hazards

    # C_h reaches -1e40 for α = 500, β = 10 a hair inside the range: the float64 hazard must
    # round like a field value (-inf, rate 0), not overflow with a warning and an inf rate.
    profile = np.zeros(5, dtype=np.float32)
    rate = np.zeros(5, dtype=np.float32)
    hazards = Hazards(
        potential=np.array([-1e40]),
        rate=np.array([-3e41]),
        first_col=np.array([1.0]),
        last_col=np.array([2.0]),
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        painted, painted_rate = widen_hazards(profile, rate, hazards)
    assert painted.tolist() == [0.0, -np.inf, -np.inf, 0.0, 0.0]
    assert painted_rate.tolist() == [0.0, 0.0, 0.0, 0.0, 0.0]
    assert painted.dtype == np.float32 and painted_rate.dtype == np.float32
