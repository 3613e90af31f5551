"""ISPField: an image-shaped potential field with its rate, and the algebra that keeps it valid.

An ISP field pairs a potential channel with its time derivative (the rate channel). Fields are
*negatively* affinely extended: a potential is finite or `-inf` (a hard constraint), never
`+inf` or NaN, and rates are always finite (0 wherever the potential is `-inf`).

Only the operations of the report's Lemmas 1 and 2 are defined, and each is closed:

- `a + b` for two fields of the same shape (subsumption by addition);
- `s * a` and `a * s` for a real scalar s with 0 < s < +inf;
- `w * a` and `a * w` for an ndarray w, broadcastable to the field's shape, finite and > 0
  everywhere (elementwise weights).

Contract (tested by hypothesis properties in `tests/test_field.py`): `-inf` stays `-inf`, never
NaN; no result holds `+inf`, NaN or a non-finite rate. Everything else (subtraction, negation,
division, powers, field * field, adding a plain number or array, a scalar or weight outside
(0, +inf)) raises `ISPFieldError`, naming the rule it breaks.

Overflow: a finite result beyond the dtype's range follows the negatively extended reals. Below
the range it becomes `-inf` (IEEE rounding; the pixel is then a hard constraint, as in
`hard_constraint` next to its range); above it saturates at the dtype's largest finite value,
because `+inf` is not a value a field may hold. Rates saturate at ± that value.
"""

from __future__ import annotations

import numbers
from typing import Any, NoReturn

import numpy as np
from numpy.typing import ArrayLike, DTypeLike, NDArray

__all__ = ["ISPField", "ISPFieldError"]


class ISPFieldError(ValueError):
    """An ISP field was built from invalid arrays, or an operation would break Lemmas 1-2."""


class ISPField:
    """An immutable ISP field: potential and rate channels of the same image shape (H, W).

    Any ndim >= 1 is accepted, but fields are meant to be image-shaped (H, W). Both channels are
    copied on construction (the caller's arrays are left untouched and writable) and stored
    read-only. float32 stays float32; float64 and integers become float64 (float16 becomes
    float32). The rate is stored in the potential's dtype.

    Args:
        potential: finite values or `-inf` (hard constraints).
        rate: d potential/dt, finite, same shape as `potential`; zeros if None. It is set to 0
            wherever the potential is `-inf`.

    Raises:
        ISPFieldError: for a NaN or `+inf` potential, a non-finite rate, a rate of another
            shape, a 0-d potential, or a dtype that is not real numbers (bool, complex, ...).

    Reference: report, "The Image Space Potential Field", Lemmas 1 and 2.
    """

    __slots__ = ("_potential", "_rate")

    # numpy must not broadcast `ndarray * field` elementwise over an object array: with this,
    # ndarray operators return NotImplemented and Python calls the field's reflected method,
    # which applies the field's rules (Lemma 2 for weights, an error for everything else).
    __array_ufunc__ = None

    _potential: NDArray[np.floating]
    _rate: NDArray[np.floating]

    def __init__(self, potential: ArrayLike, rate: ArrayLike | None = None) -> None:
        potential_arr = _as_field_array(potential, "potential", None)
        if potential_arr.ndim == 0:
            raise ISPFieldError("ISP fields are image-shaped arrays (H, W); got a 0-d potential")
        if rate is None:
            rate_arr = np.zeros_like(potential_arr)
        else:
            rate_arr = _as_field_array(rate, "rate", potential_arr.dtype)
            if rate_arr.shape != potential_arr.shape:
                raise ISPFieldError(
                    f"ISP field rate must have the potential's shape {potential_arr.shape}, "
                    f"got {rate_arr.shape}"
                )
        all_finite = bool(np.isfinite(potential_arr).all())
        if not all_finite:
            n_nan = int(np.count_nonzero(np.isnan(potential_arr)))
            if n_nan:
                raise ISPFieldError(
                    "ISP field potentials are extended reals (Lemma 2: closure): potential "
                    f"holds NaN at {n_nan} pixels"
                )
            n_pos_inf = int(np.count_nonzero(np.isposinf(potential_arr)))
            if n_pos_inf:
                raise ISPFieldError(
                    "ISP fields are negatively affinely extended: potential holds +inf at "
                    f"{n_pos_inf} pixels"
                )
        if not np.isfinite(rate_arr).all():
            n_bad = int(np.count_nonzero(~np.isfinite(rate_arr)))
            raise ISPFieldError(
                f"ISP field rates must be finite: rate holds {n_bad} non-finite values "
                f"(as {rate_arr.dtype})"
            )
        if not all_finite:  # Only -inf is left: hard constraints carry no rate.
            rate_arr[np.isneginf(potential_arr)] = 0.0
        _init(self, potential_arr, rate_arr)

    # -- construction ------------------------------------------------------------------------

    @classmethod
    def free(cls, shape: int | tuple[int, ...], dtype: DTypeLike = np.float32) -> ISPField:
        """A field of zeros (no constraint, no bias) with zero rate."""
        potential = np.zeros(shape, dtype=dtype)
        return cls(potential)

    # -- read-only view ----------------------------------------------------------------------

    @property
    def potential(self) -> NDArray[np.floating]:
        """The potential channel (read-only): finite values or `-inf`."""
        return self._potential

    @property
    def rate(self) -> NDArray[np.floating]:
        """The rate channel d potential/dt (read-only): finite, 0 where the potential is -inf."""
        return self._rate

    @property
    def shape(self) -> tuple[int, ...]:
        """The field's shape, (H, W) for an image."""
        return self._potential.shape

    @property
    def dtype(self) -> np.dtype:
        """The dtype of both channels (float32 or float64)."""
        return self._potential.dtype

    @property
    def is_blocked(self) -> NDArray[np.bool_]:
        """A new boolean mask of the hard-constraint (-inf) pixels."""
        return np.isneginf(self._potential)

    def __setattr__(self, name: str, value: Any) -> NoReturn:
        raise AttributeError(f"ISPField is immutable; cannot set {name!r}")

    def __delattr__(self, name: str) -> NoReturn:
        raise AttributeError(f"ISPField is immutable; cannot delete {name!r}")

    def __reduce__(self) -> tuple[Any, ...]:
        # The immutable __setattr__ defeats the default slot-state pickling; rebuild instead.
        return (type(self), (self._potential, self._rate))

    def __repr__(self) -> str:
        n_blocked = int(np.count_nonzero(np.isneginf(self._potential)))
        return f"ISPField(shape={self.shape}, dtype={self.dtype}, blocked_px={n_blocked})"

    # -- the algebra of Lemmas 1 and 2 -------------------------------------------------------

    def __add__(self, other: object) -> ISPField:
        """`a + b`: the sum of two fields of the same shape; rates add.

        `-inf + x = -inf` for any x in the field (no `+inf` exists, so no `-inf + inf`). Mixed
        float32/float64 operands give float64.

        Raises:
            ISPFieldError: if `other` is not an ISPField or has another shape.

        Reference: Lemmas 1 and 2 (F_3 = F_1 + F_2).
        """
        if not isinstance(other, ISPField):
            _refuse_add(other)
        if other.shape != self.shape:
            raise ISPFieldError(
                f"ISP fields add only when their shapes match: {self.shape} + {other.shape}"
            )
        dtype = np.result_type(self.dtype, other.dtype)
        # A sum of finite potentials beyond the dtype's range overflows to ±inf; `rounded_field`
        # applies the module's overflow rule, so the warning would say nothing new.
        with np.errstate(over="ignore"):
            potential = np.add(self._potential, other._potential, dtype=dtype)
            rate = np.add(self._rate, other._rate, dtype=dtype)
        return rounded_field(potential, rate, dtype)

    def __radd__(self, other: object) -> NoReturn:
        # Reached only for a non-field left operand (ndarray, number, or sum()'s start 0).
        _refuse_add(other)

    def __mul__(self, other: object) -> ISPField:
        """`a * s` or `a * w`: scale by a real scalar in (0, +inf) or by positive weights.

        The rate is scaled by the same factor. The result keeps this field's dtype. `-inf`
        times a positive finite factor is `-inf`; finite results follow the module's overflow
        rule (below the range: `-inf`; above: the largest finite value).

        Args:
            other: a real scalar s (Python or numpy number, not bool) with 0 < s < +inf, or an
                ndarray w of a real dtype, broadcastable to the field's shape, finite and > 0
                everywhere.

        Raises:
            ISPFieldError: for any other operand, naming the rule it breaks.

        Reference: Lemma 1 (s·F_1, s ∈ (0, +inf)), Lemma 2 (closure; s = +inf gives
        +inf·0), requirement 3 (elementwise weights in (0, +inf)).
        """
        if isinstance(other, ISPField):
            raise ISPFieldError(
                "ISP fields multiply only by a scalar or weights in (0, +inf) (Lemmas 1-2), "
                "not by another field: -inf · -inf = +inf would leave the negatively extended "
                "reals"
            )
        if isinstance(other, np.ndarray):
            return self._weighted(other)
        return self._scaled(_positive_scalar(other))

    def __rmul__(self, other: object) -> ISPField:
        """`s * a` or `w * a`: the same as `a * s` / `a * w` (see `__mul__`)."""
        return self.__mul__(other)

    def _scaled(self, factor: float) -> ISPField:
        dtype = self.dtype
        info = np.finfo(dtype)
        # In the field's own dtype when the factor is representable there; a float32 field
        # times 1e-50 or 1e300 is computed in float64 instead, since the factor would round to
        # 0 (and -inf·0 = NaN) or to +inf (and 0·inf = NaN).
        work = dtype if float(info.tiny) <= factor <= float(info.max) else np.dtype(np.float64)
        scalar = work.type(factor)
        with np.errstate(over="ignore", under="ignore"):  # `rounded_field` handles overflow.
            potential = np.multiply(self._potential, scalar, dtype=work)
            rate = np.multiply(self._rate, scalar, dtype=work)
        return rounded_field(potential, rate, dtype)

    def _weighted(self, weights: NDArray[Any]) -> ISPField:
        if weights.dtype.kind not in "iuf":
            raise ISPFieldError(
                "ISP field weights must be real numbers in (0, +inf) (requirement 3); got an "
                f"array of dtype {weights.dtype}"
            )
        try:
            broadcast = np.broadcast_shapes(weights.shape, self.shape)
        except ValueError:
            broadcast = None
        if broadcast != self.shape:
            raise ISPFieldError(
                f"ISP field weights of shape {weights.shape} do not broadcast to the field's "
                f"shape {self.shape}"
            )
        # NaN compares false, so this single test also rejects NaN; +inf is caught by isfinite.
        if not ((weights > 0).all() and np.isfinite(weights).all()):
            raise ISPFieldError(
                "ISP fields may only be multiplied elementwise by weights that are finite and "
                "> 0 everywhere (Lemma 2, requirement 3): w holds " + _describe_bad_weights(weights)
            )
        # The product is formed in the promoted dtype (a float64 weight may be tiny or huge for
        # float32) and rounded back to the field's dtype by `rounded_field`.
        work = np.result_type(self.dtype, weights.dtype)
        with np.errstate(over="ignore", under="ignore"):  # `rounded_field` handles overflow.
            potential = np.multiply(self._potential, weights, dtype=work)
            rate = np.multiply(self._rate, weights, dtype=work)
        return rounded_field(potential, rate, self.dtype)

    # -- operations no Lemma allows ----------------------------------------------------------

    def __sub__(self, other: object) -> NoReturn:
        raise ISPFieldError(
            "ISP fields cannot be subtracted: a - b is a + (-1)·b, and -1 is not in (0, +inf) "
            "(Lemma 1); -inf - -inf is undefined (Lemma 2)"
        )

    def __rsub__(self, other: object) -> NoReturn:
        raise ISPFieldError(
            "ISP fields cannot be subtracted from anything: x - a negates a, turning -inf into "
            "+inf (Lemmas 1-2 need like affine extensions)"
        )

    def __neg__(self) -> NoReturn:
        raise ISPFieldError(
            "ISP fields cannot be negated: -a turns -inf into +inf, and fields with mixed "
            "affine extensions break Lemmas 1-2"
        )

    def __truediv__(self, other: object) -> NoReturn:
        raise ISPFieldError(
            "ISP fields cannot be divided; the Lemmas allow only multiplication by a scalar in "
            "(0, +inf): write a * 0.5, not a / 2"
        )

    def __rtruediv__(self, other: object) -> NoReturn:
        raise ISPFieldError(
            "nothing can be divided by an ISP field: x / -inf and x / 0 leave the negatively "
            "extended reals (Lemma 2: closure)"
        )

    def __pow__(self, other: object) -> NoReturn:
        raise ISPFieldError(
            "ISP fields cannot be raised to a power: (-inf)**2 = +inf (Lemmas 1-2 allow only "
            "sums and positive scaling)"
        )

    def __rpow__(self, other: object) -> NoReturn:
        raise ISPFieldError(
            "an ISP field cannot be an exponent: x**-inf is 0 or +inf, not a potential "
            "(Lemmas 1-2 allow only sums and positive scaling)"
        )


def _init(field: ISPField, potential: NDArray[Any], rate: NDArray[Any]) -> None:
    """Freeze both (already owned) arrays and store them on `field`."""
    potential.flags.writeable = False
    rate.flags.writeable = False
    object.__setattr__(field, "_potential", potential)
    object.__setattr__(field, "_rate", rate)


def _as_field_array(x: ArrayLike, name: str, dtype: np.dtype | None) -> NDArray[np.floating]:
    """A fresh float array of `x`, in `dtype` or, if None, float32/float64 chosen from `x`."""
    arr = np.asarray(x)
    if arr.dtype.kind not in "iuf":
        raise ISPFieldError(
            f"ISP field {name} must hold real numbers, got an array of dtype {arr.dtype}"
        )
    if dtype is None:
        small_float = arr.dtype.kind == "f" and arr.dtype.itemsize <= 4
        dtype = np.dtype(np.float32 if small_float else np.float64)
    # Narrowing (long double, or a float64 rate for a float32 field) may overflow finite values
    # to ±inf; the caller's checks then report them, so the cast's own warning is redundant.
    with np.errstate(over="ignore"):
        return np.array(arr, dtype=dtype, copy=True)


def rounded_field(potential: NDArray[Any], rate: NDArray[Any], dtype: np.dtype) -> ISPField:
    """Round a result to `dtype` and apply the overflow rule; wrap it without re-validation.

    `potential` and `rate` must be fresh arrays free of NaN, with no `+inf` except from
    overflow of finite values; every operation above guarantees that.
    """
    big = np.finfo(dtype).max
    with np.errstate(over="ignore"):  # Rounding to float32 may overflow; clipped just below.
        potential = potential.astype(dtype, copy=False)
        rate = rate.astype(dtype, copy=False)
    # +inf can only be positive overflow of finite values (a field holds no +inf to start
    # from): saturate it, since +inf is not a value a field may hold.
    np.minimum(potential, big, out=potential)
    np.clip(rate, -big, big, out=rate)
    rate[np.isneginf(potential)] = 0.0
    field = object.__new__(ISPField)
    _init(field, potential, rate)
    return field


def trusted_field(potential: NDArray[Any], rate: NDArray[Any]) -> ISPField:
    """Wrap two arrays that satisfy the field invariants by construction, without checking.

    For producers that can prove validity more cheaply than the O(H*W) checks of the public
    constructor (several full-frame passes and two copies): the pipeline gathers both channels
    from per-label tables that are themselves a valid field (C_h's output, rounded to float32 by
    `rounded_field`), so every gathered pixel is valid.

    The caller guarantees: both arrays are fresh (owned by nobody else), of the same shape and
    float dtype, the potential finite or `-inf`, the rate finite and 0 where the potential is
    `-inf`. Both are frozen in place.
    """
    field = object.__new__(ISPField)
    _init(field, potential, rate)
    return field


def _refuse_add(other: object) -> NoReturn:
    raise ISPFieldError(
        "ISP fields add only to ISP fields of the same shape (Lemma 1: F_1 + F_2); got "
        f"{type(other).__name__}. Map plain values through hard_constraint or soft_constraint "
        "into an ISPField first; to sum many fields use functools.reduce(operator.add, fields)"
    )


def _positive_scalar(other: object) -> float:
    """`other` as a float in (0, +inf), or ISPFieldError naming the rule it breaks."""
    if isinstance(other, bool | np.bool_) or not isinstance(other, numbers.Real):
        raise ISPFieldError(
            "ISP fields multiply only by a real scalar in (0, +inf) or an ndarray of such "
            f"weights (Lemmas 1-2); got {type(other).__name__}: {other!r}"
        )
    try:
        factor = float(other)
    except OverflowError:  # A Python int beyond the float range.
        factor = float("inf")
    if factor != factor:
        raise ISPFieldError(
            "ISP field scalars must be real numbers in (0, +inf) (Lemma 1); got s = nan"
        )
    if factor == float("inf"):
        raise ISPFieldError(
            "ISP field scalars must be finite (Lemma 2: closure): s = +inf makes +inf · 0 "
            "indeterminate"
        )
    if factor <= 0.0:
        raise ISPFieldError(
            f"ISP field scalars must be > 0 (Lemma 1: s ∈ (0, +inf)); got s = {other!r}: "
            "0 · -inf is indeterminate and s < 0 turns -inf into +inf"
        )
    return factor


def _describe_bad_weights(weights: NDArray[Any]) -> str:
    """e.g. '2 zero, 1 negative, 0 NaN, 0 infinite entries' (only on the error path)."""
    counts = {
        "zero": np.count_nonzero(weights == 0),
        "negative": np.count_nonzero(weights < 0),
        "NaN": np.count_nonzero(np.isnan(weights)),
        "infinite": np.count_nonzero(np.isinf(weights)),
    }
    return ", ".join(f"{int(n)} {what}" for what, n in counts.items()) + " entries"
