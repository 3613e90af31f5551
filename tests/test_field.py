"""Tests of ISPField: validation on construction and the algebra of Lemmas 1 and 2.

Hypothesis properties check the closure claims (every -inf pixel survives every allowed
operation, sums keep exactly the union of the hard regions, nothing turns NaN or +inf, rates stay
finite); parametrised tests check that every forbidden operation raises ISPFieldError. pytest
runs with warnings as errors, so `-inf` arithmetic that slipped into `inf - inf` or `0 * inf`
would fail here.
"""

from __future__ import annotations

import copy
import pickle

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from isp_studio.isp.field import ISPField, ISPFieldError
from isp_studio.isp.transforms import ShapeParams, hard_constraint, soft_constraint

DTYPES = [np.float32, np.float64]

# -- strategies --------------------------------------------------------------------------------

dtypes = st.sampled_from(DTYPES)
image_shapes = hnp.array_shapes(min_dims=2, max_dims=2, min_side=1, max_side=8)
positive_scalars = st.one_of(
    st.sampled_from([1e-30, 1e30, 1.0, 0.5, 2.0]),
    st.floats(min_value=1e-30, max_value=1e30),
)


def _floats(dtype, low, high):
    """Floats in [low, high] (None: unbounded, finite) that `dtype` represents exactly."""
    width = 32 if dtype == np.float32 else 64
    # hypothesis wants bounds the width can represent; round them to the dtype.
    low = None if low is None else float(np.dtype(dtype).type(low))
    high = None if high is None else float(np.dtype(dtype).type(high))
    return st.floats(low, high, allow_nan=False, allow_infinity=False, width=width)


def _finite(dtype, bound):
    return _floats(dtype, None if bound is None else -bound, bound)


@st.composite
def fields(draw, shape=None, dtype=None, bound=1e30):
    """Random fields with -inf regions. `bound=None` allows every finite float of the dtype."""
    shape = draw(image_shapes) if shape is None else shape
    dtype = draw(dtypes) if dtype is None else dtype
    potential = draw(
        hnp.arrays(dtype, shape, elements=st.one_of(_finite(dtype, bound), st.just(-np.inf)))
    )
    rate = draw(hnp.arrays(dtype, shape, elements=_finite(dtype, bound)))
    return ISPField(potential, rate)


@st.composite
def soft_fields(draw, shape, dtype):
    """Finite bias fields made the way the controller makes them: C_s of arbitrary values."""
    low = draw(st.floats(min_value=-1e3, max_value=1e3))
    high = draw(st.floats(min_value=low, max_value=1e3))
    soft_shape = ShapeParams(
        translation=draw(st.floats(min_value=-100, max_value=100)),
        range_min=low,
        range_max=high,
        alpha=draw(st.floats(min_value=1e-3, max_value=1e3)),
        beta=draw(st.floats(min_value=1e-3, max_value=1e3)),
    )
    values = draw(hnp.arrays(dtype, shape, elements=st.floats(width=32)))
    rates = draw(hnp.arrays(np.float64, shape, elements=st.floats()))
    return ISPField(*soft_constraint(values, soft_shape, rates))


@st.composite
def field_pairs(draw, bound=1e30):
    shape = draw(image_shapes)
    return (draw(fields(shape=shape, bound=bound)), draw(fields(shape=shape, bound=bound)))


@st.composite
def fields_and_weights(draw):
    field = draw(fields())
    weight_dtype = draw(st.sampled_from([field.dtype.type, np.float64]))
    # Full-shape weights, a row of per-column weights (like the yaw decay), or a 0-d array.
    weight_shape = draw(st.sampled_from([field.shape, (1, field.shape[1]), ()]))
    weights = draw(
        hnp.arrays(weight_dtype, weight_shape, elements=_floats(weight_dtype, 1e-30, 1e30))
    )
    return field, weights


def _assert_valid(field):
    """The invariants every field holds: no NaN, no +inf, finite rates, rate 0 at -inf."""
    assert not np.isnan(field.potential).any()
    assert not np.isposinf(field.potential).any()
    assert np.isfinite(field.rate).all()
    assert (field.rate[field.is_blocked] == 0).all()
    assert field.rate.dtype == field.potential.dtype


def _assert_close(actual, expected, dtype):
    """Finite entries agree up to the dtype's rounding (and its underflow near zero)."""
    info = np.finfo(dtype)
    np.testing.assert_allclose(actual, expected, rtol=8 * info.eps, atol=float(info.tiny))


# -- Lemmas 1 and 2 as properties --------------------------------------------------------------


@given(field_pairs())
def test_sum_keeps_exactly_the_union_of_hard_regions(pair):
    a, b = pair
    out = a + b
    assert isinstance(out, ISPField)
    assert np.array_equal(out.is_blocked, a.is_blocked | b.is_blocked)
    _assert_valid(out)
    assert out.dtype == np.result_type(a.dtype, b.dtype)
    free = ~out.is_blocked
    with np.errstate(over="ignore"):  # Expected values in float64 need no overflow care here.
        expected = a.potential.astype(np.float64) + b.potential.astype(np.float64)
        expected_rate = a.rate.astype(np.float64) + b.rate.astype(np.float64)
    _assert_close(out.potential[free], expected[free], out.dtype)
    _assert_close(out.rate[free], expected_rate[free], out.dtype)


@given(field_pairs(bound=None))
def test_sum_of_extreme_fields_never_nans_or_loses_a_hard_region(pair):
    a, b = pair
    out = a + b
    assert (out.is_blocked >= (a.is_blocked | b.is_blocked)).all()
    _assert_valid(out)


@given(st.data(), image_shapes, dtypes)
def test_soft_fields_never_change_the_hard_regions(data, shape, dtype):
    hard = data.draw(fields(shape=shape, dtype=dtype))
    guidance = data.draw(soft_fields(shape, dtype))
    control_set_bias = data.draw(soft_fields(shape, dtype))
    assert not guidance.is_blocked.any()
    out = hard + guidance + control_set_bias  # F* = F + F_B^d + F_B^u
    assert np.array_equal(out.is_blocked, hard.is_blocked)
    _assert_valid(out)


@given(fields(bound=None), positive_scalars)
def test_scaling_keeps_every_hard_region_and_never_nans(field, scalar):
    for out in (scalar * field, field * scalar):
        assert isinstance(out, ISPField)
        assert out.dtype == field.dtype
        assert (out.is_blocked >= field.is_blocked).all()
        _assert_valid(out)
        # A pixel becomes -inf only when its exact product is below the dtype's range.
        new = out.is_blocked & ~field.is_blocked
        big = float(np.finfo(field.dtype).max)
        with np.errstate(over="ignore"):  # The float64 reference product may overflow too.
            assert (field.potential[new].astype(np.float64) * scalar <= -big / 2).all()
    assert np.array_equal((scalar * field).potential, (field * scalar).potential)
    assert np.array_equal((scalar * field).rate, (field * scalar).rate)


@given(fields(bound=1e4), positive_scalars)
def test_scaling_multiplies_potential_and_rate(field, scalar):
    out = scalar * field
    assert np.array_equal(out.is_blocked, field.is_blocked)  # |p·s| <= 1e34: no overflow
    expected = np.clip(field.potential.astype(np.float64) * scalar, None, np.finfo(out.dtype).max)
    expected_rate = np.clip(
        field.rate.astype(np.float64) * scalar, -np.finfo(out.dtype).max, np.finfo(out.dtype).max
    )
    free = ~out.is_blocked
    _assert_close(out.potential[free], expected[free], out.dtype)
    _assert_close(out.rate[free], expected_rate[free], out.dtype)


@given(fields_and_weights())
def test_weighting_keeps_every_hard_region_and_never_nans(data):
    field, weights = data
    for out in (weights * field, field * weights):
        assert isinstance(out, ISPField)
        assert out.dtype == field.dtype
        assert out.shape == field.shape
        assert (out.is_blocked >= field.is_blocked).all()
        _assert_valid(out)
    assert np.array_equal((weights * field).potential, (field * weights).potential)


@given(fields_and_weights())
def test_weighting_multiplies_elementwise(data):
    field, weights = data
    out = field * weights
    with np.errstate(over="ignore"):
        expected = field.potential.astype(np.float64) * weights.astype(np.float64)
    finite = np.isfinite(out.potential)
    big = np.finfo(out.dtype).max
    # Below the float32 range the product is -inf, above it saturates (the overflow rule).
    assert (expected[out.is_blocked & ~field.is_blocked] < -big / 2).all()
    _assert_close(out.potential[finite], np.minimum(expected, big)[finite], out.dtype)


# -- forbidden operations ----------------------------------------------------------------------


def _demo_field():
    potential = np.array([[0.0, -np.inf, 2.0], [-1.0, -3.0, -np.inf]], dtype=np.float32)
    return ISPField(potential, np.ones((2, 3), dtype=np.float32))


FORBIDDEN = {
    "s=0": lambda a, b: 0 * a,
    "s=0.0 right": lambda a, b: a * 0.0,
    "s=-1": lambda a, b: -1 * a,
    "s=inf": lambda a, b: np.inf * a,
    "s=nan": lambda a, b: a * np.nan,
    "s=huge int": lambda a, b: 10**400 * a,
    "s=True": lambda a, b: True * a,
    "s=np.bool_": lambda a, b: a * np.True_,
    "s=complex": lambda a, b: 2j * a,
    "s=str": lambda a, b: "2" * a,
    "s=list": lambda a, b: [2.0] * a,
    "s=None": lambda a, b: a * None,
    "w with 0": lambda a, b: np.array([[1.0, 0.0, 1.0]]) * a,
    "w with negative": lambda a, b: a * np.array([[1.0, -2.0, 1.0]]),
    "w with nan": lambda a, b: np.full((2, 3), np.nan) * a,
    "w with inf": lambda a, b: a * np.array([[1.0, np.inf, 1.0]]),
    "w bool": lambda a, b: np.ones((2, 3), dtype=bool) * a,
    "w complex": lambda a, b: np.ones((2, 3), dtype=complex) * a,
    "w wrong shape": lambda a, b: np.ones(2) * a,
    "w too big": lambda a, b: a * np.ones((4, 2, 3)),
    "a - b": lambda a, b: a - b,
    "ndarray - a": lambda a, b: np.ones((2, 3)) - a,
    "1 - a": lambda a, b: 1.0 - a,
    "-a": lambda a, b: -a,
    "a / 2": lambda a, b: a / 2,
    "1 / a": lambda a, b: 1.0 / a,
    "ndarray / a": lambda a, b: np.ones((2, 3)) / a,
    "a + 1.0": lambda a, b: a + 1.0,
    "1.0 + a": lambda a, b: 1.0 + a,
    "a + ndarray": lambda a, b: a + np.ones((2, 3)),
    "ndarray + a": lambda a, b: np.ones((2, 3)) + a,
    "sum() from 0": lambda a, b: sum([a, b]),
    "a + mismatched": lambda a, b: a + ISPField.free((3, 2)),
    "a * b": lambda a, b: a * b,
    "a ** 2": lambda a, b: a**2,
    "2 ** a": lambda a, b: 2.0**a,
}


@pytest.mark.parametrize("operation", FORBIDDEN.values(), ids=FORBIDDEN.keys())
def test_forbidden_operations_raise_isp_field_error(operation):
    a, b = _demo_field(), _demo_field()
    with pytest.raises(ISPFieldError) as excinfo:
        operation(a, b)
    assert isinstance(excinfo.value, ValueError)
    assert str(excinfo.value)  # says which rule was broken


@pytest.mark.parametrize(
    ("operation", "rule"),
    [
        (lambda a: 0.0 * a, "> 0"),
        (lambda a: np.inf * a, "finite"),
        (lambda a: a * np.array([[1.0, 0.0, -1.0]]), "1 zero, 1 negative"),
        (lambda a: a - a, "subtracted"),
        (lambda a: -a, "negated"),
        (lambda a: a / 2, "divided"),
        (lambda a: a + 1.0, "add only to ISP fields"),
        (lambda a: a * a, "not by another field"),
        (lambda a: a**2, "power"),
    ],
)
def test_errors_name_the_rule(operation, rule):
    with pytest.raises(ISPFieldError, match=rule):
        operation(_demo_field())


def test_ndarray_times_field_goes_through_the_field_rule():
    field = _demo_field()
    weights = np.array([[1.0, 2.0, 4.0]])  # per column, broadcast down the rows
    out = weights * field
    assert isinstance(out, ISPField)
    assert out.potential.tolist() == [[0.0, -np.inf, 8.0], [-1.0, -6.0, -np.inf]]
    assert out.rate.tolist() == [[1.0, 0.0, 4.0], [1.0, 2.0, 0.0]]
    with pytest.raises(ISPFieldError):
        np.array([[1.0, -2.0, 4.0]]) * field


def test_numpy_scalars_are_scalars():
    field = _demo_field()
    for scalar in (np.float64(2.0), np.float32(2.0), np.int64(2), 2, 2.0):
        out = scalar * field
        assert isinstance(out, ISPField)
        assert out.dtype == np.float32
        assert out.potential[0, 2] == 4.0


# -- overflow and edge cases, no warnings ------------------------------------------------------


def test_neg_inf_arithmetic_does_not_warn():
    blocked = ISPField(np.full((2, 2), -np.inf))
    finite = ISPField(np.array([[1.0, -1.0], [1e308, -1e308]]), np.ones((2, 2)))
    assert (blocked + finite).is_blocked.all()
    assert (blocked + blocked).is_blocked.all()
    assert ((blocked + finite).rate == 0).all()
    tiny = blocked * np.full((2, 2), 5e-324)
    assert tiny.is_blocked.all()
    assert (tiny.rate == 0).all()


def test_negative_overflow_is_neg_inf_and_positive_overflow_saturates():
    big = np.finfo(np.float32).max
    field = ISPField(np.array([[-1e30, 1e30, 0.0]], dtype=np.float32), np.array([[1e30] * 3]))
    out = field * 1e30
    assert out.potential[0, 0] == -np.inf
    assert out.potential[0, 1] == big
    assert out.potential[0, 2] == 0.0
    assert out.rate.tolist() == [[0.0, big, big]]
    doubled = ISPField(np.array([[1e308, -1e308]])) + ISPField(np.array([[1e308, -1e308]]))
    assert doubled.potential.tolist() == [[np.finfo(np.float64).max, -np.inf]]


@pytest.mark.parametrize("scalar", [1e-50, 1e-300, 1e50, 1e300])
def test_scalars_outside_float32_stay_exact_for_float32_fields(scalar):
    field = ISPField(np.array([[-np.inf, 0.0, 1.0, -1.0]], dtype=np.float32))
    out = field * scalar
    assert out.dtype == np.float32
    assert out.potential[0, 0] == -np.inf  # not -inf·0 = NaN
    assert out.potential[0, 1] == 0.0  # not 0·inf = NaN
    _assert_valid(out)


def test_mixed_dtypes_sum_to_float64():
    out = ISPField.free((2, 2), dtype=np.float32) + ISPField.free((2, 2), dtype=np.float64)
    assert out.dtype == np.float64


def test_sum_of_hard_fields_from_the_transform():
    shape = ShapeParams(range_min=0.0, range_max=1.5, alpha=25.0)
    tau_left = np.array([[0.5, 3.0], [np.inf, 2.0]], dtype=np.float32)
    tau_right = np.array([[4.0, 1.0], [np.nan, 6.0]], dtype=np.float32)
    left = ISPField(*hard_constraint(tau_left, shape, np.full((2, 2), -1.0)))
    right = ISPField(*hard_constraint(tau_right, shape))
    out = left + right
    assert out.is_blocked.tolist() == [[True, True], [True, False]]
    assert out.potential[1, 1] == pytest.approx(-25 / 0.5 - 25 / 4.5)


# -- construction ------------------------------------------------------------------------------


def test_construction_copies_and_freezes():
    potential = np.array([[0.0, -np.inf], [1.0, 2.0]])
    rate = np.array([[1.0, 5.0], [0.0, -1.0]])
    field = ISPField(potential, rate)
    assert potential.flags.writeable and rate.flags.writeable  # the caller's arrays
    potential[0, 0] = 9.0
    assert field.potential[0, 0] == 0.0
    assert field.rate.tolist() == [[1.0, 0.0], [0.0, -1.0]]  # rate 0 where -inf
    assert not field.potential.flags.writeable
    assert not field.rate.flags.writeable
    with pytest.raises(ValueError):
        field.potential[0, 0] = 1.0
    with pytest.raises(AttributeError):
        field.potential = np.zeros((2, 2))  # type: ignore[misc]
    with pytest.raises(AttributeError):
        field.anything = 1  # type: ignore[attr-defined]


def test_results_are_frozen_too():
    out = _demo_field() + _demo_field()
    assert not out.potential.flags.writeable
    assert not (_demo_field() * 2.0).rate.flags.writeable


@pytest.mark.parametrize(
    ("given_dtype", "stored_dtype"),
    [
        (np.float32, np.float32),
        (np.float64, np.float64),
        (np.int32, np.float64),
        (np.uint8, np.float64),
        (np.float16, np.float32),
    ],
)
def test_dtypes(given_dtype, stored_dtype):
    field = ISPField(np.zeros((2, 3), dtype=given_dtype), np.ones((2, 3), dtype=np.float64))
    assert field.dtype == stored_dtype
    assert field.rate.dtype == stored_dtype


def test_rate_defaults_to_zeros():
    field = ISPField(np.array([[1.0, -np.inf]], dtype=np.float32))
    assert field.rate.tolist() == [[0.0, 0.0]]
    assert field.rate.dtype == np.float32


@pytest.mark.parametrize(
    ("potential", "rate", "message"),
    [
        ([[0.0, np.inf, np.inf, np.inf]], None, r"negatively affinely extended.*\+inf at 3 pixels"),
        ([[0.0, np.nan]], None, "NaN at 1 pixels"),
        ([[0.0, 1.0]], [[np.nan, 0.0]], "rate.*finite"),
        ([[-np.inf, 1.0]], [[np.inf, 0.0]], "rate.*finite"),
        (np.zeros((1, 2), dtype=np.float32), np.array([[1e300, 0.0]]), "rate.*finite"),
        ([[0.0, 1.0]], [[0.0, 1.0, 2.0]], "shape"),
        (1.0, None, "image-shaped"),
        ([[True, False]], None, "real numbers"),
        ([[1j]], None, "real numbers"),
        ([["a"]], None, "real numbers"),
        ([[0.0]], [["a"]], "real numbers"),
    ],
)
def test_construction_refuses(potential, rate, message):
    with pytest.raises(ISPFieldError, match=message):
        ISPField(potential, rate)


def test_free_field_and_is_blocked():
    free = ISPField.free((3, 4))
    assert free.shape == (3, 4)
    assert free.dtype == np.float32
    assert (free.potential == 0).all() and (free.rate == 0).all()
    assert not free.is_blocked.any()
    assert ISPField.free((2, 2), dtype=np.float64).dtype == np.float64
    assert _demo_field().is_blocked.tolist() == [[False, True, False], [False, False, True]]


def test_copy_and_pickle_round_trip():
    field = _demo_field()
    for clone in (copy.deepcopy(field), pickle.loads(pickle.dumps(field))):
        assert np.array_equal(clone.potential, field.potential)
        assert np.array_equal(clone.rate, field.rate)
        assert not clone.potential.flags.writeable
    assert "blocked_px=2" in repr(field)


def test_equality_is_identity_not_elementwise():
    field = _demo_field()
    assert field == field
    assert field != _demo_field()
    assert bool(field)
