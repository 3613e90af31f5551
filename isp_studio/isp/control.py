"""The controller of the report's Algorithms 1 (ControlSet) and 2 (SDControl).

Both work on the horizon band of an ISP field: `band_rows` picks the rows, `reduce_band` turns
them into a per-column profile, `erode_profile` widens every hazard by the erosion margin,
`control_set` maps the eroded profile to the allowed accelerations per column and `sd_control`
adds the guidance and control-set bias profiles and chooses the command.

Contract: potentials are "higher is better"; `-inf` marks a hard constraint and survives every
stage (a `-inf` column allows only full braking and is never chosen while any finite column
exists). Potentials and their rates stay paired: the rate of a reduced or eroded column is the
rate of the pixel whose potential was taken. No stage produces NaN.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Literal

import numpy as np

from .camera import PinholeCamera
from .transforms import ShapeParams, soft_potential

BandReduce = Literal["min", "mean"]
EdgePolicy = Literal["open", "blocked"]


@dataclass(frozen=True)
class Command:
    """The command sent to the vehicle.

    Attributes:
        steer_rad: steering bearing, positive to the left.
        accel: normalised acceleration in [accel_shape.range_min, accel_shape.range_max].
        column: the chosen image column, or -1 when blocked.
        desired_column: the column nearest the desired bearing θ_d (clipped into the image).
        blocked: every column is `-inf`: full brake.
        braking_adequate: eq. (9) on the most urgent object in the band (True if none).
    """

    steer_rad: float
    accel: float
    column: int
    desired_column: int
    blocked: bool
    braking_adequate: bool = True


@dataclass(frozen=True)
class ControlSet:
    """The intermediates and result of Algorithm 1, each a (W,) array.

    Attributes:
        band_potential, band_rate: the band reduced per column (p, ṗ), weighted.
        eroded_potential, eroded_rate: the profile after the erosion w_θ (M_θ of Algorithm 1).
        a_max: per column, the largest allowed normalised acceleration; the allowed set of a
            column is [a_min, a_max].
        a_min: full brake, `accel_shape.range_min`.
    """

    band_potential: np.ndarray
    band_rate: np.ndarray
    eroded_potential: np.ndarray
    eroded_rate: np.ndarray
    a_max: np.ndarray
    a_min: float


@dataclass(frozen=True)
class Decision:
    """The result of Algorithm 2 with every intermediate kept for display.

    Attributes:
        command: the chosen command.
        guidance_bias: (W,) F_B^d along the band (finite).
        control_set_bias: (W,) F_B^u along the band (finite).
        h_profile: (W,) H, the profile the column is chosen on.
        tied: (W,) bool, the columns within `inertia` of the best (the chosen set).
    """

    command: Command
    guidance_bias: np.ndarray
    control_set_bias: np.ndarray
    h_profile: np.ndarray
    tied: np.ndarray


def band_rows(height_px: int, *, horizon_frac: float, band_height_frac: float) -> slice:
    """The rows of the horizon band: centred on `horizon_frac`·H, at least one row, inside.

    Raises:
        ValueError: if height_px < 1.
    """
    if height_px < 1:
        raise ValueError(f"height_px must be >= 1, got {height_px}")
    rows = int(np.clip(round(band_height_frac * height_px), 1, height_px))
    centre = horizon_frac * height_px
    start = int(np.clip(round(centre - rows / 2), 0, height_px - rows))
    return slice(start, start + rows)


def erosion_width_px(width_px: int, *, erosion_width_frac: float) -> int:
    """The odd erosion window nearest `erosion_width_frac`·W (at least 1)."""
    k = round(erosion_width_frac * width_px / 2)
    return 2 * max(k, 0) + 1


def yaw_decay_weights(
    bearings_rad: np.ndarray, *, decay_left: float, decay_right: float
) -> np.ndarray:
    """Per-column positive weights w = decay^|bearing in degrees| (left or right of centre).

    Multiplying a field by these weights (Lemma 2's w·F) makes finite potentials off to the
    side count less than those straight ahead; `-inf` stays `-inf`.
    """
    degrees = np.degrees(np.abs(bearings_rad))
    decay = np.where(bearings_rad >= 0.0, decay_left, decay_right)
    weights: np.ndarray = np.power(decay, degrees)
    return weights


def reduce_band(
    band_potential: np.ndarray, band_rate: np.ndarray, *, how: BandReduce = "min"
) -> tuple[np.ndarray, np.ndarray]:
    """Reduce an (h, W) band to a per-column profile (p, ṗ).

    "min" takes each column's lowest potential and the rate of that same pixel (the report);
    "mean" averages both (a column holding `-inf` stays `-inf` with rate 0).
    """
    if band_potential.ndim != 2 or band_potential.shape != band_rate.shape:
        raise ValueError(
            f"band potential and rate must be equal (h, W) arrays, got {band_potential.shape} "
            f"and {band_rate.shape}"
        )
    if how == "min":
        cols = np.arange(band_potential.shape[1])
        lowest = band_potential.min(axis=0)
        if np.isnan(lowest).any():  # argmin's rule: the first NaN of the column
            rows = np.argmin(band_potential, axis=0)
        else:
            # The first row holding the column's minimum, which is what argmin returns; a
            # reduction plus a comparison is faster than argmin along the strided axis 0.
            rows = np.argmax(band_potential == lowest, axis=0)
        return band_potential[rows, cols], band_rate[rows, cols]
    if how == "mean":
        potential = band_potential.mean(axis=0)
        rate = np.where(np.isneginf(potential), 0.0, band_rate.mean(axis=0))
        return potential, rate.astype(band_rate.dtype, copy=False)
    raise ValueError(f"band_reduce must be 'min' or 'mean', got {how!r}")


def erode_profile(
    potential: np.ndarray, rate: np.ndarray, *, width_px: int, edge: EdgePolicy = "open"
) -> tuple[np.ndarray, np.ndarray]:
    """Min-filter a per-column profile with a symmetric window of `width_px` (odd) columns.

    out[i] = min(potential[i - k : i + k + 1]), k = width_px // 2, and the rate of the column
    that gave the minimum (the nearest to i on ties). With edge="blocked" the columns beyond the
    image count as `-inf`; with "open" they are ignored.

    Raises:
        ValueError: if width_px is even or < 1, or edge is unknown.
    """
    if width_px < 1 or width_px % 2 == 0:
        raise ValueError(f"erosion width must be odd and >= 1, got {width_px}")
    if edge not in ("open", "blocked"):
        raise ValueError(f"erosion edge must be 'open' or 'blocked', got {edge!r}")
    k = width_px // 2
    if k == 0:
        return potential.copy(), rate.copy()
    pad_value = np.inf if edge == "open" else -np.inf
    if potential.ndim != 1 or rate.shape != potential.shape:
        padded = np.pad(potential, k, constant_values=pad_value)
        padded_rate = np.pad(rate, k, constant_values=0.0)
        windows = np.lib.stride_tricks.sliding_window_view(padded, width_px)
        nearest_first = windows[:, _nearest_first_offsets(k) + k]
    else:
        # The same windows, gathered with a cached index instead of rebuilt each call: the
        # bookkeeping cost more than the argmin itself on a W-long profile.
        n = potential.shape[0]
        padded = np.empty(n + 2 * k, dtype=potential.dtype)
        padded[:k] = pad_value
        padded[k : n + k] = potential
        padded[n + k :] = pad_value
        padded_rate = np.zeros(n + 2 * k, dtype=rate.dtype)
        padded_rate[k : n + k] = rate
        nearest_first = padded[_window_index(n, k)]
    # Visit the window from its centre outwards so that argmin's "first minimum" is the nearest
    # one: the rate then comes from the hazard closest to the column.
    offsets = _nearest_first_offsets(k)
    pick = offsets[np.argmin(nearest_first, axis=1)]
    source = np.arange(potential.shape[0]) + k + pick
    return padded[source], padded_rate[source]


@lru_cache(maxsize=8)
def _nearest_first_offsets(k: int) -> np.ndarray:
    """Window offsets -k..k ordered by distance from the centre, the left one first on ties."""
    offsets = np.array(sorted(range(-k, k + 1), key=lambda o: (abs(o), o)), dtype=np.intp)
    offsets.flags.writeable = False
    return offsets


@lru_cache(maxsize=8)
def _window_index(n: int, k: int) -> np.ndarray:
    """(n, 2k+1) indices into the k-padded profile: row i is column i's window, nearest first."""
    index: np.ndarray = np.arange(n, dtype=np.intp)[:, np.newaxis] + (k + _nearest_first_offsets(k))
    index.flags.writeable = False
    return index


@dataclass(frozen=True)
class Hazards:
    """Objects in the band with the columns their hazard must cover, margin included.

    Attributes:
        potential, rate: (N,) the field value (p, ṗ) of each object (its C_h).
        first_col, last_col: (N,) float, the first and last column the hazard covers.
    """

    potential: np.ndarray
    rate: np.ndarray
    first_col: np.ndarray
    last_col: np.ndarray


def widen_hazards(
    potential: np.ndarray,
    rate: np.ndarray,
    hazards: Hazards,
    *,
    column_weights: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The profile with every hazard painted over its columns, where it is lower (min).

    out[i] = min(potential[i], min over hazards h covering i of w_i·p_h), with the rate of
    the value taken (of the first such hazard on ties), so (p, ṗ) stay paired. Hazard h covers
    the columns i with first_col[h] <= i <= last_col[h] (none where either is NaN).

    Cost O(N + C) for N hazards covering C (hazard, column) pairs in all: a dense (N, W) table
    cost O(N·W) and grew with the objects in view.
    """
    if hazards.potential.size == 0:
        return potential, rate
    width = potential.shape[0]
    # The integer columns of each hazard, inside the image: ceil(first_col)..floor(last_col).
    first = np.clip(np.ceil(hazards.first_col), 0, width)
    last = np.clip(np.floor(hazards.last_col), -1, width - 1)
    covering = np.flatnonzero(first <= last)  # NaN ends compare False: no columns
    counts = (last[covering] - first[covering] + 1.0).astype(np.intp)
    # One entry per (hazard, covered column), hazard after hazard, columns ascending.
    hazard = np.repeat(covering, counts)
    starts = np.cumsum(counts) - counts  # the first entry of each hazard
    col = np.arange(hazard.size) + np.repeat(first[covering].astype(np.intp) - starts, counts)
    painted = hazards.potential[hazard]
    if column_weights is not None:
        painted = painted * column_weights[col]  # inf·w and -inf·w keep their sign: w > 0
    lowest = np.full(width, np.inf)
    with np.errstate(invalid="ignore"):  # ufunc.at flags a NaN potential; the min keeps it
        np.minimum.at(lowest, col, painted)
    # The first hazard attaining each column's minimum (a dense argmin's rule) gives the value
    # (of its sign, for ±0) and the rate. None where the minimum is NaN: the profile stays.
    n_hazards = hazards.potential.size
    source = np.full(width, n_hazards)
    ties = painted == lowest[col]
    np.minimum.at(source, col[ties], hazard[ties])
    lowest = np.full(width, np.inf)
    rates = np.zeros(width)
    covered = source < n_hazards
    lowest[covered] = hazards.potential[source[covered]]
    rates[covered] = hazards.rate[source[covered]]
    if column_weights is not None:
        lowest = lowest * column_weights
        rates = rates * column_weights
    lower = lowest < potential
    # Hazard potentials come unrounded (float64): one below the profile dtype's range rounds to
    # -inf, which is what a field holds there (transforms._finish's rule), and its rate is 0.
    with np.errstate(over="ignore"):
        out = np.where(lower, lowest, potential).astype(potential.dtype, copy=False)
    return (
        out,
        np.where(lower, np.where(np.isneginf(out), 0.0, rates), rate).astype(
            rate.dtype, copy=False
        ),
    )


def control_set(
    band_potential: np.ndarray,
    band_rate: np.ndarray,
    *,
    k_p: float,
    k_d: float,
    accel_shape: ShapeParams,
    band_reduce: BandReduce = "min",
    erosion_width_px: int = 1,
    erosion_edge: EdgePolicy = "open",
    column_weights: np.ndarray | None = None,
    hazards: Hazards | None = None,
) -> ControlSet:
    """Algorithm 1: the allowed accelerations per column from the horizon band of F.

    The band (h, W) is weighted per column (Lemma 2; weights finite and > 0), reduced per
    column, eroded with w_θ, and each column's u = k_p·p + k_d·ṗ is mapped to
    a_max = C_s(u; Γ_u). A `-inf` column allows only `accel_shape.range_min` (full brake).

    `hazards` widens each object's hazard by its own margin before the erosion (see
    `widen_hazards`): a fixed angular erosion is too narrow for near objects and too wide for
    far ones.

    Reference: report Algorithm 1.
    """
    if column_weights is not None:
        if not (np.all(np.isfinite(column_weights)) and np.all(column_weights > 0)):
            raise ValueError("column weights must be finite and > 0 (Lemma 2)")
    if column_weights is not None and _weights_keep_order(
        band_potential, column_weights, band_reduce
    ):
        # Reduce first, weight the W-long profile after: the same pixels and the same values.
        potential, rate = reduce_band(band_potential, band_rate, how=band_reduce)
        potential = potential * column_weights
        rate = rate * column_weights
    else:
        if column_weights is not None:
            # -inf · w stays -inf for w > 0, so this never produces NaN.
            band_potential = band_potential * column_weights
            band_rate = band_rate * column_weights
        potential, rate = reduce_band(band_potential, band_rate, how=band_reduce)
    if hazards is not None:
        potential, rate = widen_hazards(potential, rate, hazards, column_weights=column_weights)
    eroded_potential, eroded_rate = erode_profile(
        potential, rate, width_px=erosion_width_px, edge=erosion_edge
    )
    finite = np.isfinite(eroded_potential)
    u = np.zeros_like(eroded_potential)
    # Only finite columns get a u: k_p·(-inf) would be NaN for k_p = 0.
    u[finite] = k_p * eroded_potential[finite] + k_d * eroded_rate[finite]
    a_max = soft_potential(u, accel_shape)
    a_max = np.where(finite, a_max, accel_shape.range_min)
    return ControlSet(
        band_potential=potential,
        band_rate=rate,
        eroded_potential=eroded_potential,
        eroded_rate=eroded_rate,
        a_max=a_max,
        a_min=accel_shape.range_min,
    )


def sd_control(
    cset: ControlSet,
    *,
    camera: PinholeCamera,
    desired_bearing_rad: float,
    desired_accel: float,
    soft_shape: ShapeParams,
    guidance_gain: float,
    control_set_gain: float,
    inertia: float,
) -> Decision:
    """Algorithm 2: choose the steering column and the acceleration.

    H = M_θ + F_B^d + F_B^u along the band, where M_θ is the eroded profile of Algorithm 1 and
    the bias profiles are soft constraints, C_s(-guidance_gain·|θ_i - θ_d| in degrees) and
    C_s(control_set_gain·a_max_i), so they are finite. Bias fields are constant down the rows,
    so the min over the band of F + F_B equals the band profile plus the bias profiles.

    The chosen set is every finite column within `inertia` of max H; the chosen column is the
    one of that set nearest the desired column (never "leftmost"). Steer is θ_d exactly when
    θ_d is in view and its column is in the chosen set (a free field never biases steering),
    else the chosen column's bearing. accel = the allowed value nearest a_d,
    clip(a_d, a_min, a_max[chosen]). If every column is `-inf`: full brake, `blocked`.

    Reference: report Algorithm 2. Departure: H is built on the eroded profile M_θ rather than
    on the raw band so that the erosion margin also keeps the steering away from hazards.
    """
    width = cset.eroded_potential.shape[0]
    if width != camera.width_px:
        raise ValueError(f"profile has {width} columns, camera has {camera.width_px}")
    bearings = _bearings(camera)
    # The image edges are columns -0.5 and W - 0.5 (bearings atan2(cx, fx) and
    # atan2(cx - W, fx)). Adding half a column's angle to the outermost centre's bearing
    # overshot them, by far for a wide camera: at 170° on two columns it let θ_d = 90.8° count
    # as in view and steer beyond ±90°.
    left_edge = float(camera.column_bearing(-0.5))
    right_edge = float(camera.column_bearing(width - 0.5))
    in_view = right_edge <= desired_bearing_rad <= left_edge
    desired_column = int(camera.column_of_bearing(desired_bearing_rad))

    offset_deg = np.degrees(np.abs(bearings - desired_bearing_rad))
    guidance_bias = soft_potential(-guidance_gain * offset_deg, soft_shape)
    if control_set_gain == 0.0 and np.isfinite(cset.a_max).all():
        # 0·a_max is ±0 in every column, and C_s(+0) = C_s(-0) (a zero's sign cannot survive
        # the translation and the scaling by -α): the bias is one constant (the default case).
        control_set_bias = np.full(width, _soft_at_zero(soft_shape))
    else:
        control_set_bias = soft_potential(control_set_gain * cset.a_max, soft_shape)
    h_profile = cset.eroded_potential + guidance_bias + control_set_bias

    finite = np.isfinite(h_profile)
    if not finite.any():
        command = Command(
            steer_rad=0.0,
            accel=float(cset.a_min),
            column=-1,
            desired_column=desired_column,
            blocked=True,
        )
        return Decision(command, guidance_bias, control_set_bias, h_profile, finite)

    best = float(h_profile[finite].max())
    tied = finite & (h_profile >= best - inertia)
    # The tied column nearest the desired one; of two equally near, the higher H, then the left.
    distance = np.where(tied, np.abs(np.arange(width) - desired_column), width)
    nearest = np.flatnonzero(distance == distance.min())
    chosen = int(nearest[np.argmax(h_profile[nearest])])
    if in_view and tied[desired_column]:
        chosen = desired_column
        steer = float(desired_bearing_rad)
    else:
        steer = float(bearings[chosen])
    accel = float(np.clip(desired_accel, cset.a_min, cset.a_max[chosen]))
    command = Command(
        steer_rad=steer,
        accel=accel,
        column=chosen,
        desired_column=desired_column,
        blocked=False,
    )
    return Decision(command, guidance_bias, control_set_bias, h_profile, tied)


#: Weights in [2**-873, 2**896) keep every product of a float32 potential normal and finite
#: in float64 (float32 magnitudes lie in [2**-149, 2**128)).
_ORDER_SAFE_WEIGHTS = (2.0**-873, 2.0**896)


def _weights_keep_order(band: np.ndarray, weights: np.ndarray, how: str) -> bool:
    """Whether min-reducing `band` before weighting it equals weighting it first, exactly.

    True for a float32 band, float64 per-column weights in `_ORDER_SAFE_WEIGHTS` and "min". Two
    distinct float32 values differ by at least 2**-24 relative, and rounding their products
    with one weight w > 0 to float64 moves each by at most 2**-53 relative (when the product
    is normal and finite), so weighting keeps every order and every tie down a column: the
    first lowest row is the same pixel, and its value and rate are the same products.
    `-inf`, zeros of either sign and NaN keep their places too. The (h, W) products are then
    two W-long ones (the pipeline's band is float32, its yaw-decay weights float64 in (0, 1]).
    """
    if how != "min" or band.dtype != np.float32 or weights.dtype != np.float64:
        return False
    if weights.ndim != 1 or weights.shape[0] != band.shape[-1] or band.ndim != 2:
        return False
    lo, hi = _ORDER_SAFE_WEIGHTS
    return bool(weights.min() >= lo and weights.max() < hi)


@lru_cache(maxsize=8)
def _bearings(camera: PinholeCamera) -> np.ndarray:
    """`camera.bearings()`, cached per (frozen) camera; read-only."""
    bearings = camera.bearings()
    bearings.flags.writeable = False
    return bearings


@lru_cache(maxsize=16)
def _soft_at_zero(shape: ShapeParams) -> np.float64:
    """C_s(0) as float64, cached per (frozen) shape: the control-set bias at zero gain."""
    value: np.float64 = soft_potential(np.zeros(1), shape)[0]
    return value
