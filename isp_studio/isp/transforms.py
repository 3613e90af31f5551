"""Potential transforms: measurements and bias values into the potential space.

Two transforms map pixel values into potentials, each together with its time derivative:

- `hard_constraint` (C_h, report eqs. 3/4) maps values inside the closed range
  `[range_min, range_max]` to `-inf` (an asymptotic region) and every other value to a finite
  potential at most `translation`.
- `soft_constraint` (C_s, eqs. 5/6) is a logistic into `[range_min, range_max]`; its output is
  always finite, so a soft (bias) field can never create or remove a hard constraint.

Contract (tested by hypothesis properties in `tests/test_transforms.py`):

- `-inf` stays `-inf`, never NaN: C_h yields values in `[-inf, translation]`, C_s values in
  `[range_min, range_max]`; neither ever yields NaN or `+inf`, and every rate is finite.
- A NaN measurement fails safe: C_h(NaN) = `-inf`, C_s(NaN) = `range_min`, both with rate 0.
- A NaN or infinite input rate (d value/dt) counts as 0: the field must never hold a
  non-finite rate, and no finite rate can be derived from an unknown one.
- No input, however extreme, makes numpy warn.
- Both work on scalars and arrays (`value` and `rate` broadcast). The result has the dtype of
  `value`: float32 (and float16) give float32, everything else (float64, integers, bools,
  Python numbers) float64. Scalars in give numpy scalars out.

Both transforms are evaluated in float64 and rounded to the result dtype at the end, so shape
parameters are used exactly as given and float32 inputs lose no accuracy in between.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["ShapeParams", "hard_constraint", "soft_constraint", "soft_potential"]

_F64_MAX = float(np.finfo(np.float64).max)


@dataclass(frozen=True, kw_only=True)
class ShapeParams:
    """Shape parameters Γ = <t, c_lo, c_hi, α, β> of a constraint transform.

    Attributes:
        translation: t; the y-translation t_y of C_h, the x-translation t_x of C_s.
        range_min: c_lo, lower end of the closed range [c_lo, c_hi].
        range_max: c_hi, upper end of the range; `range_min <= range_max`.
        alpha: α > 0, scale (C_h) or steepness (C_s).
        beta: β > 0, exponent (C_h) or asymmetry (C_s).

    All values are stored as Python floats.

    Raises:
        TypeError: naming the field, if a value is not a real number (bools included).
        ValueError: naming the field, if a value is not finite, if α or β is not > 0, or if
            `range_min > range_max`.

    Reference: report eqs. (3) and (5), Γ of Algorithm 1.
    """

    translation: float = 0.0
    range_min: float
    range_max: float
    alpha: float = 1.0
    beta: float = 1.0

    def __post_init__(self) -> None:
        for name in ("translation", "range_min", "range_max", "alpha", "beta"):
            value = getattr(self, name)
            if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Real):
                raise TypeError(f"ShapeParams.{name} must be a real number, got {value!r}")
            try:
                number = float(value)
            except OverflowError:  # a Python int beyond the float range
                number = math.inf
            if not math.isfinite(number):
                raise ValueError(f"ShapeParams.{name} must be finite, got {value!r}")
            object.__setattr__(self, name, number)
        for name in ("alpha", "beta"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"ShapeParams.{name} must be > 0, got {getattr(self, name)!r}")
        if self.range_min > self.range_max:
            raise ValueError(
                f"ShapeParams.range_min must be <= range_max ({self.range_max!r}), "
                f"got {self.range_min!r}"
            )


def hard_constraint(value: ArrayLike, shape: ShapeParams, rate: ArrayLike = 0.0) -> tuple[Any, Any]:
    """Hard constraint transform C_h and its time derivative.

    With t = `translation`, [c_lo, c_hi] = [`range_min`, `range_max`], v = `value`,
    v̇ = `rate`:

    - v < c_lo: potential `t - α(c_lo - v)^(-β)`, rate `-αβ(c_lo - v)^(-β-1)·v̇`
    - c_lo <= v <= c_hi (closed): potential `-inf`, rate 0
    - v > c_hi: potential `t - α(v - c_hi)^(-β)`, rate `+αβ(v - c_hi)^(-β-1)·v̇`

    The rate is the exact time derivative. The report's eq. (4) gives `+αβ(c_lo - v)^(-β-1)·v̇`
    on the v < c_lo branch, which has the wrong sign: there the potential falls as v rises
    towards c_lo.

    Edge cases:

    - v = ±inf gives `(t, 0)`, the limit of both outer branches.
    - v = NaN gives `(-inf, 0)`: an unknown measurement is treated as a violation (fail safe).
    - A NaN or infinite v̇ counts as 0.
    - Very close to the range the potential can be below the dtype's most negative float: it
      then *is* `-inf` (with rate 0), as inside the range.
    - Where the potential is finite but its rate exceeds the dtype's range, the rate is clipped
      to the largest finite float of the result dtype (with its sign).

    Args:
        value: measurement(s), e.g. τ [s]; any real dtype, scalar or array.
        shape: the shape parameters Γ.
        rate: d value/dt, broadcast against `value`.

    Returns:
        (potential, potential_rate) with the broadcast shape and the dtype of `value` (see the
        module docstring); numpy scalars if both inputs are scalars. The potential lies in
        `[-inf, t]` and is never NaN; the rate is finite and 0 wherever the potential is -inf.

    Raises:
        TypeError: if `value` or `rate` is not real-valued (complex, strings, objects).

    Reference: report eqs. (3) and (4), with the sign of (4) corrected on the v < c_lo branch.
    """
    out_dtype = _result_dtype(value)
    v, v_rate, scalar = _broadcast(value, rate)
    lo, hi = shape.range_min, shape.range_max
    t, alpha, beta = shape.translation, shape.alpha, shape.beta

    below = v < lo
    # NaN compares false both ways, so NaN is blocked together with the closed range.
    blocked = v > hi
    blocked |= below
    np.logical_not(blocked, out=blocked)
    # The distance from v to the range: outside it exactly one of the two differences is
    # positive (lo <= hi). It overflows to +inf only when it truly exceeds the float64 range,
    # and d**-β = 0 is then its exact floating-point value. (In-place steps here and below
    # save full-size temporaries.)
    with np.errstate(over="ignore"):
        distance = lo - v
        np.maximum(distance, v - hi, out=distance)
    # On blocked pixels the distance is <= 0 or NaN; a harmless 1 keeps the powers below from
    # warning, and those pixels are overwritten with -inf afterwards.
    distance[blocked] = 1.0

    # d**-β (and α·d**-β) overflows to +inf right next to the range: the true potential is then
    # below -max and rounds to -inf. No NaN is possible: d > 0, α and β are finite and > 0.
    with np.errstate(over="ignore", under="ignore"):
        falloff = np.power(distance, -beta)
        potential = falloff * -alpha
        potential += t
    potential[blocked] = -np.inf

    potential_rate = np.zeros_like(potential)
    if v_rate.any():  # The default rate 0 needs no derivative.
        # slope = αβ·d^(-β-1) = α·d^-β/d·β, saving a second power. Never NaN: d^-β = inf only
        # for tiny d and d = inf only with d^-β = 0, so no inf/inf; α then β one at a time,
        # because α·β itself could overflow and then meet a 0 (v = ±inf) as inf·0.
        with np.errstate(over="ignore", under="ignore"):
            slope = falloff  # reused in place: the potential no longer needs it
            slope *= alpha
            slope /= distance
            slope *= beta
        # d/dt of t - α·d^-β is αβ·d^(-β-1)·ḋ, with ḋ = -v̇ below the range and +v̇ above it.
        np.negative(slope, out=slope, where=below)
        # Multiply only where the result is needed: elsewhere slope may be inf and v̇ may be
        # 0, and inf·0 would be NaN.
        moving = np.isfinite(potential)
        moving &= v_rate != 0.0
        with np.errstate(over="ignore"):
            np.multiply(slope, v_rate, out=potential_rate, where=moving)
    return _finish(potential, potential_rate, out_dtype, lo=-np.inf, hi=np.inf, scalar=scalar)


def soft_constraint(value: ArrayLike, shape: ShapeParams, rate: ArrayLike = 0.0) -> tuple[Any, Any]:
    """Soft constraint transform C_s, a logistic into [c_lo, c_hi], and its time derivative.

    With z = -α(v - t_x - c_mid) and c_mid = (c_lo + c_hi)/2:

        C_s  = c_lo + (c_hi - c_lo)·(1 + e^z)^(-1/β)
        dC_s/dt = (c_hi - c_lo)·(α/β)·σ(z)·(1 + e^z)^(-1/β)·v̇,   σ(z) = e^z/(1 + e^z)

    Evaluated in a stable form: (1 + e^z)^(-1/β) = exp(-softplus(z)/β) with
    softplus(z) = max(z, 0) + log1p(e^-|z|), and σ(z) = exp(min(z, 0) - log1p(e^-|z|)). So C_s
    reaches exactly `range_min` at v = -inf and exactly `range_max` at v = +inf for any β (1e-3
    and 1000 included), where its rate is 0, and nothing overflows into NaN.

    Edge cases:

    - v = NaN gives `(range_min, 0)` (fail safe: the least preferred bias).
    - A NaN or infinite v̇ counts as 0.
    - The potential is clipped into [c_lo, c_hi] (rounding cannot leave the range); for a
      float32 result the bounds are c_lo and c_hi rounded to float32, and the potential is
      also kept within float32's finite range.
    - The rate is clipped to the largest finite float of the result dtype (with its sign).

    Args:
        value: bias value(s); any real dtype, scalar or array.
        shape: the shape parameters Γ.
        rate: d value/dt, broadcast against `value`.

    Returns:
        (potential, potential_rate) with the broadcast shape and the dtype of `value`; numpy
        scalars if both inputs are scalars. Both are always finite.

    Raises:
        TypeError: if `value` or `rate` is not real-valued (complex, strings, objects).

    Reference: report eqs. (5) and (6).
    """
    out_dtype = _result_dtype(value)
    v, v_rate, scalar = _broadcast(value, rate)
    lo, hi = shape.range_min, shape.range_max
    alpha, beta = shape.alpha, shape.beta
    # Halves first: lo + hi and hi - lo can overflow for extreme ranges, their halves cannot.
    mid = 0.5 * lo + 0.5 * hi
    half_span = 0.5 * hi - 0.5 * lo

    unknown = np.isnan(v)
    # (v - t) - c_mid, never v - (t + c_mid): t + c_mid could overflow to inf and give inf - inf
    # at v = inf. When the exponent overflows to ±inf the logistic has saturated and ±inf is its
    # exact limit. (In-place steps here and below save full-size temporaries.)
    with np.errstate(over="ignore"):
        z = v - shape.translation
        z -= mid
        z *= -alpha
    z[unknown] = 0.0  # A harmless substitute; these pixels are overwritten below.

    with np.errstate(over="ignore", under="ignore"):
        # softplus(z) = log(1 + e^z) = max(z, 0) + L with L = log1p(e^-|z|) in [0, log 2];
        # e^-|z| never overflows.
        log_term = np.abs(z)
        np.negative(log_term, out=log_term)
        np.exp(log_term, out=log_term)
        np.log1p(log_term, out=log_term)
        g = np.maximum(z, 0.0)
        g += log_term
        # softplus/β overflows to +inf for tiny β: exp(-inf) = 0 is the exact limit.
        g /= -beta
        np.exp(g, out=g)  # g = (1 + e^z)^(-1/β) in [0, 1]
        # The convex combination is exact at g = 0 and g = 1, unlike c_lo + (c_hi - c_lo)·g,
        # and has no (c_hi - c_lo) that could overflow.
        potential = 1.0 - g
        potential *= lo
        potential += g * hi
    potential[unknown] = lo

    potential_rate = np.zeros_like(potential)
    # A degenerate range is a constant, and the default rate 0 needs no derivative.
    if half_span > 0.0 and v_rate.any():
        # σ(z) = e^z/(1 + e^z) = exp(z - softplus(z)) = exp(min(z, 0) - L): no overflow, and
        # no inf - inf at z = ±inf (L = 0 there).
        sigma = np.minimum(z, 0.0)
        sigma -= log_term
        np.exp(sigma, out=sigma)
        # Each factor keeps the product finite-or-±inf and never meets inf·0: σ·g·v̇ is finite,
        # and α, 1/β, half_span and 2 are finite and > 0.
        with np.errstate(over="ignore", under="ignore"):
            np.multiply(sigma, g, out=potential_rate)
            potential_rate *= v_rate
            potential_rate *= alpha
            potential_rate /= beta
            potential_rate *= half_span
            potential_rate *= 2.0
        potential_rate[unknown] = 0.0
    return _finish(potential, potential_rate, out_dtype, lo=lo, hi=hi, scalar=scalar)


def soft_potential(value: np.ndarray, shape: ShapeParams) -> np.ndarray:
    """`soft_constraint(value, shape)[0]` for an array: the potential without the rate.

    The controller never reads the rates of its bias profiles and of a_max, and computing them
    was half of `soft_constraint`'s cost; on a W-long profile the cost is the number of numpy
    calls, not the arithmetic. This repeats `soft_constraint`'s float64 operations in the same
    order and rounds like its `_finish`, so the potential is bit-identical
    (`tests/test_fastpath.py` compares the two on random inputs, NaN and ±inf included).
    """
    out_dtype = _result_dtype(value)
    v = _as_float64(value, "value")
    lo, hi = shape.range_min, shape.range_max
    mid = 0.5 * lo + 0.5 * hi
    unknown = np.isnan(v)
    any_unknown = bool(unknown.any())
    with np.errstate(over="ignore", under="ignore"):
        z = v - shape.translation
        z -= mid
        z *= -shape.alpha
        if any_unknown:
            z[unknown] = 0.0
        e = np.exp(-np.abs(z))
        softplus = np.maximum(z, 0.0)
        softplus += np.log1p(e)
        softplus /= -shape.beta
        g = np.exp(softplus)
        potential = lo * (1.0 - g)
        potential += hi * g
        if any_unknown:
            potential[unknown] = lo
        # transforms._finish, potential channel: round to the result dtype, clip into the
        # range brought into that dtype's finite range.
        potential = potential.astype(out_dtype, copy=False)
    big = float(np.finfo(out_dtype).max)
    floor = min(max(lo, -big), big)
    ceiling = min(max(hi, -big), big)
    np.clip(potential, out_dtype.type(floor), out_dtype.type(ceiling), out=potential)
    return potential


def _result_dtype(value: ArrayLike) -> np.dtype:
    """float32 for float16/float32 input, float64 for every other real input."""
    dtype = np.asarray(value).dtype
    if dtype.kind == "f" and dtype.itemsize <= 4:
        return np.dtype(np.float32)
    return np.dtype(np.float64)


def _as_float64(x: ArrayLike, name: str) -> NDArray[np.float64]:
    """`x` as a float64 array; finite values beyond float64 (long double) saturate."""
    arr = np.asarray(x)
    if arr.dtype.kind not in "biuf":
        raise TypeError(f"{name} must be real-valued, got dtype {arr.dtype}")
    if arr.dtype.kind == "f" and arr.dtype.itemsize > 8:
        # Narrowing a long double: saturate finite values so the cast cannot overflow them
        # into infinities (and warn); ±inf and NaN pass through unchanged.
        arr = np.where(np.isfinite(arr), np.clip(arr, -_F64_MAX, _F64_MAX), arr)
    return arr.astype(np.float64, copy=False)


def _broadcast(
    value: ArrayLike, rate: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], bool]:
    """`value` and the cleaned `rate` as float64, broadcast together, at least 1-d; scalar?

    Scalars are computed as 1-element arrays (ufuncs would turn 0-d results into immutable
    scalars) and turned back into scalars by `_finish`.
    """
    v, v_rate = _as_float64(value, "value"), _finite_or_zero(rate)
    if v.shape != v_rate.shape:  # broadcast_arrays costs more than C_h on the pipeline's labels
        v, v_rate = np.broadcast_arrays(v, v_rate)
    if v.ndim == 0:
        return v.reshape(1), v_rate.reshape(1), True
    return v, v_rate, False


def _finite_or_zero(rate: ArrayLike) -> NDArray[np.float64]:
    """The input rate as float64, with NaN and ±inf replaced by 0 (an unknown rate)."""
    arr = _as_float64(rate, "rate")
    return np.where(np.isfinite(arr), arr, 0.0)


def _finish(
    potential: NDArray[np.float64],
    potential_rate: NDArray[np.float64],
    dtype: np.dtype,
    *,
    lo: float,
    hi: float,
    scalar: bool,
) -> tuple[Any, Any]:
    """Round both channels to `dtype`, keeping the module's contract; 0-d becomes scalar.

    The potential is clipped into [lo, hi] rounded to `dtype` and never rises to +inf: a value
    above the dtype's range saturates at its largest float, one below it becomes -inf (for
    lo = -inf) exactly as in float64. The rate is clipped to the dtype's finite range and is 0
    wherever the potential is -inf. With `scalar`, both come back as numpy scalars.
    """
    big = float(np.finfo(dtype).max)
    with np.errstate(over="ignore"):
        # Rounding float64 to float32 overflows (with a warning) beyond float32's range; the
        # clips below then put each channel back where the contract wants it.
        potential = potential.astype(dtype, copy=False)
        potential_rate = potential_rate.astype(dtype, copy=False)
    # The bounds themselves are first brought into the dtype's finite range (so that, e.g., a
    # range beyond float32 cannot make the clip produce ±inf); lo = -inf stays -inf.
    floor = min(max(lo, -big), big) if math.isfinite(lo) else -math.inf
    ceiling = min(max(hi, -big), big)
    np.clip(potential, dtype.type(floor), dtype.type(ceiling), out=potential)
    np.clip(potential_rate, -big, big, out=potential_rate)
    potential_rate[np.isneginf(potential)] = 0.0
    if scalar:
        return potential[0], potential_rate[0]
    return potential, potential_rate
