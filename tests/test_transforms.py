"""Tests of the potential transforms C_h and C_s (report eqs. 3-6) and of ShapeParams.

Hand-computed values for each branch, numerical derivatives for the rates, and hypothesis
properties for the contract: C_h never yields NaN or +inf, C_s always lands finite inside its
range, rates are finite, and nothing warns (pytest runs with warnings as errors).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from isp_studio.isp.transforms import ShapeParams, hard_constraint, soft_constraint

UNIT = ShapeParams(range_min=0.0, range_max=1.0)  # t = 0, [0, 1], α = 1, β = 1
F64_MAX = np.finfo(np.float64).max

# Inputs that have broken transforms elsewhere: infinities, NaN, the float64 extremes, the
# range bounds themselves and values a hair (1e-300, one ulp, one subnormal) away from them.
NASTY_VALUES = np.array(
    [
        np.inf,
        -np.inf,
        np.nan,
        1e308,
        -1e308,
        F64_MAX,
        -F64_MAX,
        0.0,
        -0.0,
        1.0,
        -1e-300,
        1e-300,
        1.0 + 1e-300,
        1.0 - 1e-300,
        np.nextafter(1.0, 2.0),
        np.nextafter(0.0, -1.0),
        5e-324,
        -5e-324,
        0.5,
        2.0,
        -1.0,
    ]
)
NASTY_RATES = np.array([0.0, 1.0, -1.0, np.nan, np.inf, -np.inf, 1e308, -1e308, 5e-324])
NASTY_SHAPES = [
    UNIT,
    ShapeParams(range_min=0.0, range_max=1.0, alpha=1000.0, beta=1000.0),
    ShapeParams(range_min=0.0, range_max=1.0, alpha=1e-3, beta=1e-3),
    ShapeParams(translation=-1e308, range_min=-1e308, range_max=1e308, alpha=1e308, beta=1e-300),
    ShapeParams(translation=1e308, range_min=-F64_MAX, range_max=F64_MAX, alpha=5e-324),
    ShapeParams(range_min=1e308, range_max=F64_MAX, alpha=1e308, beta=5e-324),
    ShapeParams(range_min=0.25, range_max=0.25),
]


# -- ShapeParams -------------------------------------------------------------------------------


def test_shape_params_defaults_and_floats():
    shape = ShapeParams(range_min=0, range_max=2)
    assert (shape.translation, shape.range_min, shape.range_max) == (0.0, 0.0, 2.0)
    assert (shape.alpha, shape.beta) == (1.0, 1.0)
    assert all(type(getattr(shape, f.name)) is float for f in dataclasses.fields(shape))
    assert type(ShapeParams(range_min=np.float32(0.5), range_max=1).range_min) is float


def test_shape_params_is_frozen_and_keyword_only():
    with pytest.raises(dataclasses.FrozenInstanceError):
        UNIT.alpha = 2.0  # type: ignore[misc]
    with pytest.raises(TypeError):
        ShapeParams(0.0, 0.0, 1.0)  # type: ignore[misc]


def test_shape_params_allows_a_degenerate_range():
    assert ShapeParams(range_min=1.5, range_max=1.5).range_max == 1.5


@pytest.mark.parametrize(
    ("field", "bad"),
    [
        ("translation", math.nan),
        ("translation", math.inf),
        ("range_min", -math.inf),
        ("range_min", math.nan),
        ("range_max", math.inf),
        ("alpha", math.nan),
        ("alpha", math.inf),
        ("alpha", 0.0),
        ("alpha", -1.0),
        ("beta", math.nan),
        ("beta", 0.0),
        ("beta", -2.0),
        ("range_min", 2.0),  # > range_max
        ("alpha", 10**400),  # an int beyond the float range
    ],
)
def test_shape_params_refuses_bad_values_naming_the_field(field, bad):
    kwargs = {"range_min": 0.0, "range_max": 1.0, field: bad}
    with pytest.raises(ValueError, match=field):
        ShapeParams(**kwargs)


@pytest.mark.parametrize("bad", [True, "1.0", None, 1j])
def test_shape_params_refuses_non_numbers_naming_the_field(bad):
    with pytest.raises(TypeError, match="beta"):
        ShapeParams(range_min=0.0, range_max=1.0, beta=bad)


# -- hard_constraint: hand-computed values -----------------------------------------------------


@pytest.mark.parametrize(
    ("shape", "value", "expected"),
    [
        (UNIT, 2.0, -1.0),  # -(2 - 1)^-1
        (UNIT, -1.0, -1.0),  # -(0 - -1)^-1
        (UNIT, 3.0, -0.5),  # -(3 - 1)^-1
        (UNIT, -0.5, -2.0),  # -(0.5)^-1
        (UNIT, 0.5, -math.inf),  # inside
        (UNIT, 0.0, -math.inf),  # the closed lower bound
        (UNIT, 1.0, -math.inf),  # the closed upper bound
        (ShapeParams(range_min=0, range_max=1, alpha=3, beta=2), 3.0, -0.75),  # -3·2^-2
        (ShapeParams(range_min=0, range_max=1, alpha=3, beta=2), -2.0, -0.75),
        (ShapeParams(translation=5, range_min=0, range_max=1), 2.0, 4.0),
        (ShapeParams(translation=5, range_min=0, range_max=1), math.inf, 5.0),
        (ShapeParams(translation=5, range_min=0, range_max=1), -math.inf, 5.0),
        (UNIT, math.nan, -math.inf),  # fail safe
    ],
)
def test_hard_constraint_hand_computed(shape, value, expected):
    potential, rate = hard_constraint(value, shape, 1.0)
    assert potential == pytest.approx(expected, rel=1e-15)
    if math.isinf(expected) or math.isinf(value):
        assert rate == 0.0


@pytest.mark.parametrize(
    ("value", "value_rate", "expected_rate"),
    [
        (2.0, 1.0, 1.0),  # +αβ(v - c_hi)^-2 · v̇ = 1
        (3.0, 2.0, 0.5),  # 1·(2)^-2·2
        (-1.0, 1.0, -1.0),  # -αβ(c_lo - v)^-2 · v̇: rising towards the range lowers it
        (-0.5, -1.0, 4.0),  # -(0.5)^-2·(-1)
        (0.5, 7.0, 0.0),  # inside: -inf has no rate
        (math.inf, 3.0, 0.0),
        (-math.inf, 3.0, 0.0),
        (math.nan, 3.0, 0.0),
    ],
)
def test_hard_constraint_rate_hand_computed(value, value_rate, expected_rate):
    _, rate = hard_constraint(value, UNIT, value_rate)
    assert rate == pytest.approx(expected_rate, rel=1e-15)


def test_hard_constraint_rate_has_the_true_sign_below_the_range():
    # The report's eq. (4) says +αβ(c_lo - v)^(-β-1)·v̇ here; the potential falls as v rises.
    below_now, rate = hard_constraint(-1.0, UNIT, 1.0)
    below_later, _ = hard_constraint(-0.999, UNIT)
    assert below_later < below_now
    assert rate < 0


@pytest.mark.parametrize("value_rate", [math.nan, math.inf, -math.inf])
def test_hard_constraint_non_finite_rate_counts_as_zero(value_rate):
    potential, rate = hard_constraint(2.0, UNIT, value_rate)
    assert potential == -1.0
    assert rate == 0.0


def test_hard_constraint_overflows_to_neg_inf_next_to_the_range():
    steep = ShapeParams(range_min=0.0, range_max=1.0, beta=2.0)
    potential, rate = hard_constraint(np.array([-1e-300, 1.0 + 1e-15]), steep, 1.0)
    assert potential[0] == -math.inf  # 1e600 is beyond float64
    assert rate[0] == 0.0
    assert np.isfinite(potential[1])


def test_hard_constraint_clips_an_overflowing_rate():
    # Potential -1e200 is finite, its derivative 1e400 is not: the rate saturates.
    potential, rate = hard_constraint(-1e-200, UNIT, 1.0)
    assert potential == pytest.approx(-1e200)
    assert rate == -F64_MAX
    _, rate_above = hard_constraint(1.0 + 1e-15, UNIT, -1e300)
    assert rate_above == -F64_MAX


@pytest.mark.parametrize(
    "shape",
    [
        UNIT,
        ShapeParams(translation=2, range_min=-1, range_max=3, alpha=25, beta=1.7),
        ShapeParams(range_min=0, range_max=1.5, alpha=0.3, beta=0.4),
    ],
)
@pytest.mark.parametrize("distance", [0.05, 0.7, 3.0, 40.0])
@pytest.mark.parametrize("side", ["below", "above"])
def test_hard_constraint_rate_matches_a_central_difference(shape, distance, side):
    value = shape.range_min - distance if side == "below" else shape.range_max + distance
    value_rate = -1.3
    h = 1e-6 * distance
    ahead, _ = hard_constraint(value + h, shape)
    behind, _ = hard_constraint(value - h, shape)
    _, rate = hard_constraint(value, shape, value_rate)
    assert rate == pytest.approx((ahead - behind) / (2 * h) * value_rate, rel=1e-5)


# -- soft_constraint: hand-computed values -----------------------------------------------------


def test_soft_constraint_is_exactly_mid_range_at_c_mid():
    potential, rate = soft_constraint(0.5, UNIT, 1.0)
    assert potential == 0.5
    # (c_hi - c_lo)·(α/β)·σ(0)·2^-1 = 1·1·0.5·0.5
    assert rate == pytest.approx(0.25, rel=1e-15)
    potential32, _ = soft_constraint(np.float32(0.5), UNIT)
    assert potential32 == np.float32(0.5)


@pytest.mark.parametrize(
    ("shape", "value", "expected"),
    [
        (UNIT, 0.5 + math.log(3.0), 0.75),  # (1 + 1/3)^-1
        (UNIT, 0.5 - math.log(3.0), 0.25),  # (1 + 3)^-1
        (ShapeParams(range_min=0, range_max=1, beta=2), 0.5, 2**-0.5),
        (ShapeParams(translation=2, range_min=0, range_max=1), 2.5, 0.5),
        (ShapeParams(range_min=-50, range_max=50, alpha=0.2), 0.0, 0.0),
        (ShapeParams(range_min=-1, range_max=3, alpha=2), 1.0 + math.log(3.0) / 2, 2.0),
        (ShapeParams(range_min=0.25, range_max=0.25), 123.0, 0.25),
    ],
)
def test_soft_constraint_hand_computed(shape, value, expected):
    potential, _ = soft_constraint(value, shape)
    assert potential == pytest.approx(expected, rel=1e-14, abs=1e-15)


@pytest.mark.parametrize("beta", [1e-3, 1.0, 1000.0])
@pytest.mark.parametrize("limits", [(0.0, 1.0), (-50.0, 50.0), (0.1, 0.7), (-3.0, -2.9)])
def test_soft_constraint_reaches_the_bounds_exactly_at_infinity(beta, limits):
    shape = ShapeParams(range_min=limits[0], range_max=limits[1], beta=beta)
    potential, rate = soft_constraint(np.array([-np.inf, np.inf]), shape, 5.0)
    assert potential.tolist() == list(limits)
    assert rate.tolist() == [0.0, 0.0]


def test_soft_constraint_nan_is_range_min_with_zero_rate():
    shape = ShapeParams(range_min=-2.0, range_max=3.0)
    assert soft_constraint(math.nan, shape, 1.0) == (-2.0, 0.0)


@pytest.mark.parametrize("value_rate", [math.nan, math.inf, -math.inf])
def test_soft_constraint_non_finite_rate_counts_as_zero(value_rate):
    potential, rate = soft_constraint(0.5, UNIT, value_rate)
    assert potential == 0.5
    assert rate == 0.0


@pytest.mark.parametrize(
    "shape",
    [
        UNIT,
        ShapeParams(translation=-6, range_min=-1, range_max=1, alpha=0.8, beta=1.0),
        ShapeParams(translation=1, range_min=-50, range_max=50, alpha=0.2, beta=0.3),
        ShapeParams(range_min=0, range_max=1, alpha=3, beta=4),
    ],
)
@pytest.mark.parametrize("offset", [-4.0, -0.6, 0.0, 0.6, 4.0])  # both signs of z
def test_soft_constraint_rate_matches_a_central_difference(shape, offset):
    value = shape.translation + 0.5 * (shape.range_min + shape.range_max) + offset / shape.alpha
    value_rate = 0.7
    h = 1e-6
    ahead, _ = soft_constraint(value + h, shape)
    behind, _ = soft_constraint(value - h, shape)
    _, rate = soft_constraint(value, shape, value_rate)
    assert rate == pytest.approx((ahead - behind) / (2 * h) * value_rate, rel=1e-5)


def test_soft_constraint_rate_matches_eq_6():
    shape = ShapeParams(translation=0.3, range_min=-1, range_max=2, alpha=1.5, beta=0.7)
    value = 1.1
    z = -shape.alpha * (value - shape.translation - 0.5)
    eq6 = 3 * shape.alpha * math.exp(z) / (shape.beta * (1 + math.exp(z)) ** (1 + 1 / shape.beta))
    _, rate = soft_constraint(value, shape, 2.0)
    assert rate == pytest.approx(eq6 * 2.0, rel=1e-13)


# -- dtypes, scalars, broadcasting -------------------------------------------------------------


@pytest.mark.parametrize("transform", [hard_constraint, soft_constraint])
def test_float32_in_float32_out(transform):
    value = np.array([-1.0, 0.5, 2.0, np.inf, np.nan], dtype=np.float32)
    potential, rate = transform(value, UNIT, np.ones(5, dtype=np.float64))
    assert potential.dtype == np.float32
    assert rate.dtype == np.float32
    scalar_potential, scalar_rate = transform(np.float32(2.0), UNIT, 1.0)
    assert scalar_potential.dtype == np.float32
    assert scalar_rate.dtype == np.float32


@pytest.mark.parametrize("transform", [hard_constraint, soft_constraint])
def test_ints_and_python_numbers_give_float64(transform):
    potential, rate = transform(np.array([-1, 0, 2, 3]), UNIT, np.int16(1))
    assert potential.dtype == np.float64
    assert rate.dtype == np.float64
    scalar_potential, scalar_rate = transform(2, UNIT)
    assert isinstance(scalar_potential, float)
    assert isinstance(scalar_rate, float)
    assert np.ndim(scalar_potential) == 0


@pytest.mark.parametrize("transform", [hard_constraint, soft_constraint])
def test_value_and_rate_broadcast(transform):
    value = np.array([[-1.0], [0.5], [2.0]])
    rate = np.array([[0.0, 1.0, -2.0, 4.0]])
    potential, potential_rate = transform(value, UNIT, rate)
    assert potential.shape == potential_rate.shape == (3, 4)
    for row in range(3):
        for col in range(4):
            one = transform(value[row, 0], UNIT, rate[0, col])
            assert potential[row, col] == one[0]
            assert potential_rate[row, col] == one[1]


@pytest.mark.parametrize("transform", [hard_constraint, soft_constraint])
def test_refuses_complex_and_text(transform):
    with pytest.raises(TypeError, match="value"):
        transform(np.array([1j]), UNIT)
    with pytest.raises(TypeError, match="rate"):
        transform(1.0, UNIT, "fast")


def test_float32_hard_overflow_becomes_neg_inf_not_a_warning():
    value = np.array([-1e-30, 1.0 + 2**-23, 1e-45], dtype=np.float32)  # 1e30, 8e6, inside
    potential, rate = hard_constraint(value, ShapeParams(range_min=0, range_max=1, beta=2), 1e30)
    assert potential[0] == -np.inf  # 1e60 is beyond float32
    assert rate[0] == 0.0
    assert np.isfinite(potential[1])
    assert rate[1] == np.finfo(np.float32).max
    assert potential[2] == -np.inf


# -- no warnings, ever; the contract on nasty inputs -------------------------------------------


def _check_hard(potential, rate):
    assert not np.isnan(potential).any()
    assert not np.isposinf(potential).any()
    assert np.isfinite(rate).all()
    assert (rate[np.isneginf(potential)] == 0).all()


def _check_soft(potential, rate, shape, dtype):
    # For float32 the bounds are the range rounded to float32, within float32's finite range.
    big = float(np.finfo(dtype).max)
    lo = dtype.type(min(max(shape.range_min, -big), big))
    hi = dtype.type(min(max(shape.range_max, -big), big))
    assert np.isfinite(potential).all()
    assert ((potential >= lo) & (potential <= hi)).all()
    assert np.isfinite(rate).all()


@pytest.mark.parametrize("shape", NASTY_SHAPES)
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_nasty_inputs_never_warn_and_keep_the_contract(shape, dtype):
    with np.errstate(over="ignore"):  # The float32 test array itself rounds 1e308 to inf.
        value = NASTY_VALUES.astype(dtype)[:, None]
    rate = NASTY_RATES[None, :]
    hard_potential, hard_rate = hard_constraint(value, shape, rate)
    soft_potential, soft_rate = soft_constraint(value, shape, rate)
    assert hard_potential.dtype == soft_potential.dtype == dtype
    _check_hard(hard_potential, hard_rate)
    _check_soft(soft_potential, soft_rate, shape, np.dtype(dtype))
    # ±inf values: (translation, 0) and the exact range bounds.
    assert hard_rate[:2].tolist() == [[0.0] * NASTY_RATES.size] * 2
    if abs(shape.translation) <= float(np.finfo(dtype).max):
        assert (hard_potential[:2] == dtype(shape.translation)).all()
    assert (soft_rate[:2] == 0).all()


def test_values_at_the_bounds_and_a_hair_outside():
    value = np.array([0.0, 1.0, -1e-300, np.nextafter(1.0, 2.0), -5e-324])
    potential, rate = hard_constraint(value, UNIT, 1.0)
    assert potential[:2].tolist() == [-math.inf, -math.inf]
    assert potential[2] == pytest.approx(-1e300)
    assert potential[3] == pytest.approx(-1 / 2.220446049250313e-16)
    assert potential[4] == -math.inf  # -1/5e-324 overflows
    _check_hard(potential, rate)


# -- hypothesis properties ---------------------------------------------------------------------

finite_floats = st.floats(allow_nan=False, allow_infinity=False)
positive_floats = st.floats(min_value=0.0, exclude_min=True, allow_infinity=False)


@st.composite
def shape_params(draw):
    low, high = sorted([draw(finite_floats), draw(finite_floats)])
    return ShapeParams(
        translation=draw(finite_floats),
        range_min=low,
        range_max=high,
        alpha=draw(positive_floats),
        beta=draw(positive_floats),
    )


@st.composite
def values_and_rates(draw):
    dtype = draw(st.sampled_from([np.float32, np.float64]))
    width = 32 if dtype == np.float32 else 64
    shape = draw(hnp.array_shapes(min_dims=1, max_dims=2, max_side=6))
    value = draw(hnp.arrays(dtype, shape, elements=st.floats(width=width)))
    rate = draw(hnp.arrays(np.float64, shape, elements=st.floats()))
    return value, rate


@given(shape_params(), values_and_rates())
def test_soft_output_is_always_finite_and_in_range(shape, data):
    value, rate = data
    potential, potential_rate = soft_constraint(value, shape, rate)
    assert potential.dtype == value.dtype
    _check_soft(potential, potential_rate, shape, value.dtype)


@given(shape_params(), values_and_rates())
def test_hard_output_is_never_nan_or_pos_inf(shape, data):
    value, rate = data
    potential, potential_rate = hard_constraint(value, shape, rate)
    assert potential.dtype == value.dtype
    _check_hard(potential, potential_rate)
    value64 = value.astype(np.float64)  # Compare as the transform does, in float64.
    inside = (value64 >= shape.range_min) & (value64 <= shape.range_max)
    assert np.isneginf(potential[inside | np.isnan(value)]).all()


@given(shape_params(), finite_floats, finite_floats)
def test_soft_constraint_is_monotone(shape, first, second):
    low, high = sorted([first, second])
    at_low, at_high = float(soft_constraint(low, shape)[0]), float(soft_constraint(high, shape)[0])
    # Up to rounding: a few ulps of the output, not a property of exact arithmetic.
    assert at_low - at_high <= 4 * math.ulp(max(abs(at_low), abs(at_high)))
