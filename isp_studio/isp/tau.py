"""Time-to-contact τ from the change of an object's image scale, its rate τ̇ and the braking test.

Reference: report section "Obtaining Hard Constraint Values", eq. (7) (τ = s/ṡ) and eq. (9)
(the τ̇ >= -0.5 braking decision, Lee 1976).

Model. A face parallel to the image plane at depth Z, of physical extent S, has image scale
`s = f*S/Z` under a pinhole camera, so `s ∝ 1/Z` and the inverse scale `q = 1/s ∝ Z`. Under a
constant closing speed v, `Z(t) = Z_k - v*(t - t_k)` is linear in time, hence so is q, and
`τ = Z/v = s/ṡ`. Every estimator here is exact for that model (up to rounding).

Contracts:
- τ [s] is `+inf` for an unchanged scale (not approaching) and negative for a receding object
  (its magnitude is then the time since the object would have been at the camera).
- Invalid scales (non-positive or non-finite, except NaN as "missing" where documented) and
  `dt_s <= 0` raise `ValueError` naming the value; nothing here emits a numpy warning.
- Scalar inputs give numpy scalars, array inputs arrays (like a ufunc).

`measure_label_scales` turns a label image into per-label scales in one pass over the image.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from functools import lru_cache
from typing import Literal

import cv2
import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "BRAKING_TAU_RATE_THRESHOLD",
    "LabelRuns",
    "LabelScales",
    "braking_adequate",
    "fit_tau",
    "fit_tau_odometry",
    "label_runs",
    "measure_label_runs",
    "measure_label_scales",
    "run_column_sums",
    "tau_from_scale",
    "tau_from_scale_history",
    "tau_from_scale_odometry",
    "tau_rate",
]

BRAKING_TAU_RATE_THRESHOLD = -0.5

#: F statistic above which the "auto" fit takes the parabola: with one extra parameter,
#: 10 is well beyond the 0.1 % point of F(1, n) for n >= 10, so pixel noise alone almost never
#: picks the noisier model.
CURVATURE_F_CRITICAL = 10.0

#: The "auto" fit's change test looks at the newest RECENT_FRAMES residuals (1/3 s at 30 Hz)
#: and refits those frames alone when their mean is REGIME_Z_CRITICAL standard errors off.
#: The residuals are in-sample (the fit already leans toward the new regime), which deflates
#: z: in head_on its largest value was 2.8, hence a low threshold; on steady approaches it
#: changes nothing measurable (synthetic 5 m/s approach: 0.7 % median error either way).
RECENT_FRAMES = 10
REGIME_Z_CRITICAL = 1.5
"""τ̇ at or above this means the current deceleration stops short of contact (eq. 9, Lee 1976).

τ̇ = -0.5 is constant deceleration that stops exactly at contact; τ̇ = -1 is no braking at all.
"""


def _check_dt(dt_s: float) -> float:
    dt = float(dt_s)
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt_s must be finite and > 0, got {dt!r}")
    return dt


def _first(values: np.ndarray, bad: np.ndarray) -> float:
    """The first offending element, for error messages."""
    return float(values[bad].flat[0])


def _check_scale(name: str, scale: np.ndarray, *, allow_nan: bool) -> None:
    valid = np.isfinite(scale) & (scale > 0.0)
    bad = ~(valid | np.isnan(scale)) if allow_nan else ~valid
    if bad.any():
        kind = "finite and > 0 (NaN = not measured)" if allow_nan else "finite and > 0"
        raise ValueError(f"{name} must be {kind}, got {_first(scale, bad)!r}")


def tau_from_scale(scale: ArrayLike, prev_scale: ArrayLike, dt_s: float) -> np.ndarray | np.float64:
    """Two-frame time-to-contact τ [s] from the scale now and one frame earlier.

    The discrete form of eq. (7) with the backward difference ṡ = (s_k - s_{k-1})/Δt is
    `τ = s_k/ṡ - Δt = Δt*s_{k-1}/(s_k - s_{k-1})`. Derivation of its exactness: with s = c/Z
    (pinhole camera, c = f*S) and a constant closing speed v, Z_{k-1} = Z_k + v*Δt, so

        Δt*s_{k-1}/(s_k - s_{k-1}) = Δt*(c/Z_{k-1}) / (c/Z_k - c/Z_{k-1})
                                   = Δt*Z_k / (Z_{k-1} - Z_k) = Δt*Z_k/(v*Δt) = Z_k/v,

    the true τ at frame k. The bare s_k/ṡ equals Z_{k-1}/v, τ one frame ago; hence the `- Δt`.
    The result is independent of c, so any measure proportional to the true extent works.

    Args:
        scale: s_k, image scale now [px or any unit], finite and > 0. Broadcasts with
            `prev_scale`.
        prev_scale: s_{k-1}, the scale one frame earlier, same unit, finite and > 0.
        dt_s: Δt, the time between the two frames [s], finite and > 0.

    Returns:
        τ [s]: `+inf` where the scale is unchanged, negative where it shrank (receding),
        float64. Huge but finite approach rates can overflow to `±inf`, which is their limit.

    Raises:
        ValueError: if any scale is not finite and > 0, or `dt_s` is not finite and > 0.

    Reference: eq. (7).
    """
    dt = _check_dt(dt_s)
    s_k = np.asarray(scale, dtype=np.float64)
    s_prev = np.asarray(prev_scale, dtype=np.float64)
    _check_scale("scale", s_k, allow_nan=False)
    _check_scale("prev_scale", s_prev, allow_nan=False)
    s_k, s_prev = np.broadcast_arrays(s_k, s_prev)
    change = s_k - s_prev
    changed = change != 0.0
    tau = np.full(s_k.shape, np.inf)
    # Tiny changes of huge scales overflow to ±inf, the correct limit; not worth a warning.
    with np.errstate(over="ignore"):
        np.divide(dt * s_prev, change, out=tau, where=changed)
    return tau[()]


def tau_from_scale_history(
    scales: ArrayLike,
    dt_s: float,
    *,
    degree: Literal[1, 2, "auto"] = 1,
) -> np.ndarray:
    """Least-squares τ [s] per label from a window of (noisy, e.g. pixel-quantised) scales.

    Under a constant closing speed the inverse scale q = 1/s is linear in time (q ∝ Z, see the
    module docstring). Per label, fit `q = a + b*t` by ordinary least squares over the frames
    where the label was measured, with t = 0 at the current frame, and return
    `τ = -q̂(0)/b = -a/b`, where q̂(0) = a is the fitted inverse scale now and -b/q̂(0) the
    relative closing rate. For noise-free data this is exactly Z_k/v; with two samples at
    consecutive frames it equals `tau_from_scale` (the line through two points). Fitting q
    rather than s is what makes the model linear; pixel noise on s is then weighted ∝ 1/s², i.e.
    the fit trusts the large (near, relatively precise) scales more, which is what we want.

    Computed with masked sums over the window (no loop over labels), O(K*L) time and memory.
    The fit is centred on the current sample and the mean sample time, so unchanged scales give
    a slope of exactly 0 and hence τ = +inf.

    Args:
        scales: (K, L) scales, K frames oldest -> newest (row K-1 is the current frame), one
            column per label; NaN where the label was not measured in that frame; every other
            value finite and > 0. The frames are Δt apart.
        dt_s: Δt, the time between consecutive frames [s], finite and > 0.
        degree: 1 fits a line (constant closing speed); 2 fits a parabola, exact for a
            constant closing *acceleration* (Z, hence q, is then quadratic in t), so braking or
            accelerating does not bias τ; labels with fewer than 3 samples fall back to the
            line. "auto" fits both and keeps the parabola only where its curvature is
            significant (F statistic > CURVATURE_F_CRITICAL, at least 4 samples): the line
            while the closing speed is steady (4x less noise), the parabola while it changes.
            τ = -q̂(0)/q̂'(0) either way.

    Returns:
        (L,) float64 τ [s]:
        - NaN where the current frame's sample is missing or fewer than 2 samples are valid;
        - `+inf` where the fitted slope b is exactly 0 (not approaching);
        - negative where b > 0 (receding), consistent with `tau_from_scale`;
        - 0.0 (contact now, fail safe) where b < 0 but the fitted inverse scale now is <= 0.
          That needs grossly inconsistent data (e.g. a label whose scale jumped a hundredfold
          because two objects merged); reporting the negative ratio would call an approaching
          object receding.

    Raises:
        ValueError: if `scales` is not 2-D, holds a value that is neither NaN nor finite and
            > 0, or `dt_s` is not finite and > 0.

    Reference: eq. (7).
    """
    dt = _check_dt(dt_s)
    s = np.asarray(scales, dtype=np.float64)
    if s.ndim != 2:
        raise ValueError(f"scales must be a (K, L) array, got shape {s.shape}")
    _check_scale("scales", s, allow_nan=True)
    if s.shape[0] >= 2 and degree not in (1, 2, "auto"):
        raise ValueError(f"degree must be 1, 2 or 'auto', got {degree!r}")
    return fit_tau(s, dt, degree)


#: Ego-speed deviations below this [m] are too small to tell the ego's closing motion from the
#: object's own: the odometry fit's coefficient of the travel deviation is held toward 0 by a
#: ridge penalty of this size (see `tau_from_scale_odometry`). 5 cm is a tenth of a pixel of
#: scale change for a 1.5 m object at 10 m.
TRAVEL_FLOOR_M = 0.05

#: The smallest sample weight of the odometry fit (exp(−age/memory) is floored at it).
MIN_WEIGHT = 1e-6


def tau_from_scale_odometry(
    scales: ArrayLike,
    dt_s: float,
    *,
    travel_m: ArrayLike,
    speed_mps: float,
    memory_s: float,
) -> np.ndarray:
    """τ [s] per label from a window of scales and the ego's own motion (odometry).

    Model. For a face at depth Z along the current optical axis, q = 1/s = Z/c (c = f·S, see
    the module docstring). Between frame j and now the depth changes by what the ego drove,
    D_j (known from odometry), and by what the object drove toward the camera, w·t_j, with w
    its own closing speed, constant over the window:

        Z_j = Z_now + D_j + w·t_j,      t_j = time from frame j to now (>= 0).

    With E_j = D_j − v·t_j (v the ego's speed now) the inverse scale is linear in three
    unknowns, q_j = a + g·t_j + b·E_j, with a = Z_now/c, b = 1/c and g = (v + w)/c, so that

        τ = Z_now / (v + w) = a / g.

    E_j is what the ego drove beyond a constant speed v: braking, setting off, stopping.
    A plain line through 1/s (b = 0) reads such changes as changes of τ; this model takes
    them out, which is exact for any ego speed profile and an object of constant velocity.
    When the ego's speed was constant, E = 0 and b is undetermined but irrelevant (τ = a/g
    either way): a ridge penalty Σw·TRAVEL_FLOOR_M² on b makes the solve regular and
    continuous in the data (no model choice, no threshold: the same inputs to the last bit
    give the same τ, and neighbouring inputs neighbouring τ).

    Samples are weighted by exp(−t_j/memory_s) (recursive least squares with exponential
    forgetting): the object's velocity may change slowly, and older, smaller scales carry
    more relative pixel noise.

    Args:
        scales: (K, L) scales, oldest first (row K−1 is now), NaN where not measured; every
            other value finite and > 0. Scales of earlier frames must already be expressed in
            the current camera orientation (see `pipeline`: the ego's rotation changes the
            depth along the axis without any approach).
        dt_s: Δt between consecutive frames [s], finite and > 0.
        travel_m: (K,) D_j, the ego's displacement from frame j to now projected on the current
            optical axis [m] (0 for the last row; positive when it drove forward).
        speed_mps: v, the ego's forward speed now [m/s], finite.
        memory_s: the forgetting time constant [s], finite and > 0.

    Returns:
        (L,) float64 τ [s]: NaN where the current sample is missing or fewer than 2 samples
        are valid; +inf where g = 0 exactly; negative where g < 0 (receding); 0.0 (contact,
        fail safe) where g > 0 but the fitted inverse scale now a <= 0.

    Raises:
        ValueError: for a `scales` that is not 2-D or holds an invalid value, a `travel_m`
            that is not (K,) and finite, a non-finite `speed_mps`, or a bad `dt_s` or
            `memory_s`.

    Reference: eq. (7), with the ego's motion taken out.
    """
    dt = _check_dt(dt_s)
    s = np.asarray(scales, dtype=np.float64)
    if s.ndim != 2:
        raise ValueError(f"scales must be a (K, L) array, got shape {s.shape}")
    _check_scale("scales", s, allow_nan=True)
    travel = np.asarray(travel_m, dtype=np.float64)
    if travel.shape != (s.shape[0],) or not np.isfinite(travel).all():
        raise ValueError(f"travel_m must be ({s.shape[0]},) and finite, got shape {travel.shape}")
    if not math.isfinite(float(speed_mps)):
        raise ValueError(f"speed_mps must be finite, got {speed_mps!r}")
    memory = float(memory_s)
    if not (math.isfinite(memory) and memory > 0.0):
        raise ValueError(f"memory_s must be finite and > 0, got {memory_s!r}")
    return fit_tau_odometry(s, dt, travel, float(speed_mps), memory)


def fit_tau_odometry(
    s: np.ndarray, dt: float, travel: np.ndarray, speed: float, memory_s: float
) -> np.ndarray:
    """`tau_from_scale_odometry` on checked inputs.

    Extreme inputs (frame intervals of 1e300 s, travels near float64's limit) overflow; such
    labels get no estimate (NaN), never a warning or an exception.
    """
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        return _fit_tau_odometry_unguarded(s, dt, travel, speed, memory_s)


def _fit_tau_odometry_unguarded(
    s: np.ndarray, dt: float, travel: np.ndarray, speed: float, memory_s: float
) -> np.ndarray:
    n_frames, n_labels = s.shape
    tau = np.full(n_labels, np.nan)
    if n_frames < 2:
        return tau
    valid = ~np.isnan(s)
    fit = valid[-1] & (valid.sum(axis=0) >= 2)
    if not fit.any():
        return tau
    valid = valid[:, fit]
    q = 1.0 / np.where(valid, s[:, fit], 1.0)
    q_now = q[-1]
    # Centred on the current sample: unchanged scales give dq = 0 exactly, hence g = 0, τ = inf.
    dq = np.where(valid, q - q_now, 0.0)
    t_s = dt * (n_frames - 1 - np.arange(n_frames, dtype=np.float64))
    deviation_m = travel - speed * t_s
    # Floored so that the solve stays regular for any frame interval: at 30 Hz the floor is
    # reached only by samples older than 14 memories, far beyond any window.
    weight = np.maximum(np.exp(-t_s / memory_s), MIN_WEIGHT)
    w = np.where(valid, weight[:, np.newaxis], 0.0)
    # Weighted normal equations of dq = a' + g·t + b·E per label (a' = a − q_now), every label
    # at once: regressors (K, 3), moments (L, 3, 3).
    regressors = np.stack([np.ones(n_frames), t_s, deviation_m], axis=1)
    outer = regressors[:, :, np.newaxis] * regressors[:, np.newaxis, :]  # (K, 3, 3)
    normal = np.einsum("kl,kij->lij", w, outer)
    normal[:, 2, 2] += normal[:, 0, 0] * TRAVEL_FLOOR_M**2
    rhs = np.einsum("kl,ki->li", w * dq, regressors)
    # Two distinct frames make [1, t] regular; the ridge term makes b's row regular. Extreme
    # inputs can still overflow or round the matrix singular: no estimate for those labels.
    regular = np.isfinite(normal).all(axis=(1, 2)) & np.isfinite(rhs).all(axis=1)
    regular &= np.linalg.det(np.where(regular[:, None, None], normal, np.eye(3))) != 0.0
    coeffs = np.full(rhs.shape, np.nan)
    if regular.any():
        coeffs[regular] = np.linalg.solve(normal[regular], rhs[regular][..., np.newaxis])[..., 0]
    intercept = q_now + coeffs[:, 0]
    # q_j = a + g·t_j: q grows into the past for an approaching object, so g > 0 approaches.
    closing = coeffs[:, 1]
    tau_fit = np.full(closing.shape, np.inf)
    moving = closing != 0.0
    with np.errstate(over="ignore", invalid="ignore"):  # g of ~1e-300 gives ±inf, its limit
        np.divide(intercept, closing, out=tau_fit, where=moving)
    tau_fit[(closing > 0.0) & (intercept <= 0.0)] = 0.0
    tau_fit[~regular] = np.nan  # their coefficients are NaN: no estimate
    tau[fit] = tau_fit
    return tau


def fit_tau(s: np.ndarray, dt: float, degree: Literal[1, 2, "auto"]) -> np.ndarray:
    """`tau_from_scale_history` on checked inputs (its recursion skips the checks)."""
    n_frames, n_labels = s.shape
    tau = np.full(n_labels, np.nan)
    if n_frames < 2:
        return tau
    valid = ~np.isnan(s)
    n_valid = valid.sum(axis=0)
    fit = valid[-1] & (n_valid >= 2)
    if not fit.any():
        return tau
    # Work on the fittable labels only; every reduction below is a masked sum over axis 0.
    valid = valid[:, fit]
    q = 1.0 / np.where(valid, s[:, fit], 1.0)
    q_now = q[-1]
    # Frame index relative to now (K-1 -> 0). Using frames, not seconds, keeps t integral so
    # the mean sample time is exact for gap-free windows; Δt rescales at the end.
    powers = _frame_powers(n_frames)
    t = powers[1][:, np.newaxis]
    # Σ t^k over each label's valid frames, k = 0..4, in one product. The terms are integers
    # and so are their partial sums (below 2**53 for any window up to 120 frames), so these
    # are exact in any order of summation: the same bits as masked sums.
    moments = powers @ valid
    n = moments[0]
    t_mean = moments[1] / n
    t_dev = np.where(valid, t - t_mean, 0.0)
    dq = np.where(valid, q - q_now, 0.0)  # exactly 0 for an unchanged scale
    s_tt = (t_dev * t_dev).sum(axis=0)  # > 0: at least two distinct frames
    s_tq = (t_dev * dq).sum(axis=0)
    slope = s_tq / s_tt  # b, inverse scale per frame
    intercept = q_now + (dq.sum(axis=0) / n - slope * t_mean)  # q̂(0)
    changed = np.zeros(n.shape, dtype=bool)
    if degree in (2, "auto"):
        quadratic = n >= (3 if degree == 2 else 4)
        if quadratic.any():
            dq_q, valid_q = dq[:, quadratic], valid[:, quadratic]
            a2, b2, c2 = _parabola(powers, moments[:, quadratic], dq_q)
            if degree == "auto":
                # Keep the line unless the curvature is significant (F-test, one extra
                # parameter): the parabola's extra freedom costs about 4x the noise.
                a1 = intercept[quadratic] - q_now[quadratic]
                # For scales near 1e-300 the squared residuals of 1/s overflow: the F statistic
                # is then NaN and the line is kept, the change test sees σ = inf and no change.
                with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
                    residual1 = np.where(valid_q, dq_q - a1 - slope[quadratic] * t, 0.0)
                    rss1 = (residual1**2).sum(0)
                    fit2 = a2 + b2 * t + c2 * t * t
                    rss2 = (np.where(valid_q, dq_q - fit2, 0.0) ** 2).sum(0)
                    dof = n[quadratic] - 3.0
                    f_stat = np.where(rss2 > 0, (rss1 - rss2) * dof / rss2, np.inf)
                use = np.where(rss1 > 0, f_stat > CURVATURE_F_CRITICAL, False)
            else:
                use = np.ones(a2.shape, dtype=bool)
            chosen = np.flatnonzero(quadratic)[use]
            slope[chosen] = b2[use]
            intercept[chosen] = q_now[chosen] + a2[use]
            if degree == "auto":
                fitted = np.where(use, fit2, a1 + slope[quadratic] * t)
                changed[quadratic] = _regime_changed(
                    dq_q - fitted, valid_q, n[quadratic], params=np.where(use, 3.0, 2.0)
                )

    tau_fit = np.full(slope.shape, np.inf)
    moving = slope != 0.0
    with np.errstate(over="ignore"):  # slopes of ~1e-300 give ±inf, their limit
        np.divide(-intercept * dt, slope, out=tau_fit, where=moving)
    tau_fit[(slope < 0.0) & (intercept <= 0.0)] = 0.0
    if degree == "auto" and n_frames > RECENT_FRAMES and changed.any():
        # The newest samples left the fitted curve (the ego braked or set off): the window
        # mixes two regimes, so fit the line to the recent frames alone.
        tau_fit[changed] = fit_tau(s[-RECENT_FRAMES:, fit][:, changed], dt, 1)
    tau[fit] = tau_fit
    return tau


def _regime_changed(
    residual: np.ndarray, valid: np.ndarray, n: np.ndarray, *, params: np.ndarray
) -> np.ndarray:
    """Per column: do the newest RECENT_FRAMES residuals sit off the fit as a group?

    z = |mean recent residual| · sqrt(count) / σ, σ from all `n` valid residuals with
    `params` parameters fitted; True where z > REGIME_Z_CRITICAL.
    """
    r = np.where(valid, residual, 0.0)
    n_recent = valid[-RECENT_FRAMES:].sum(axis=0)  # the newest rows: t > -RECENT_FRAMES
    dof = n - params
    ok = (n_recent >= 3) & (dof > 0) & (n > n_recent)
    with np.errstate(over="ignore"):  # huge 1/s: σ = inf, z = 0 (see the F-test above)
        sigma = np.sqrt((r * r).sum(axis=0) / np.where(ok, dof, 1.0))
    mean_recent = r[-RECENT_FRAMES:].sum(axis=0) / np.maximum(n_recent, 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.abs(mean_recent) * np.sqrt(n_recent) / sigma
    changed: np.ndarray = ok & (sigma > 0) & (z > REGIME_Z_CRITICAL)
    return changed


@lru_cache(maxsize=8)
def _frame_powers(n_frames: int) -> np.ndarray:
    """(5, K) t**k for k = 0..4, t the frame index relative to now (K-1 -> 0); read-only."""
    t = np.arange(n_frames, dtype=np.float64) - (n_frames - 1)
    powers = np.stack([t**k for k in range(5)])
    powers.flags.writeable = False
    return powers


def _parabola(
    powers: np.ndarray, moments: np.ndarray, dq: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per column, the least-squares parabola dq = a + b·t + c·t² over the valid rows.

    `powers` is `_frame_powers(K)`, `moments` (5, L) the sums Σ t^k (k = 0..4) over each
    column's valid frames, `dq` (K, L) the data, 0 where not valid. Returns (a, b, c); a is
    the value at t = 0 (now), b the slope there. Solved from the 3×3 normal equations of every
    label at once; t is in frames, 0 at the current frame.

    Why not a closed form (Cramer's rule): the "auto" F statistic lands *exactly* on
    CURVATURE_F_CRITICAL for common pixel-quantised histories (two scale levels, e.g. 8 + 2
    frames), so the last bit of the fit decides line or parabola, and τ then differs by a
    factor of 4. Any other rounding of the solve changes closed-loop runs; this keeps the
    solve's inputs, hence its output, bit-identical to the masked-sum formulation and only
    removes the bookkeeping around it.
    """
    normal = moments[_HANKEL].transpose(2, 0, 1)  # N[i, j] = Σ t^(i+j), (L, 3, 3)
    rhs = (powers[:3, :, np.newaxis] * dq).sum(axis=1)  # Σ t^k·dq, k = 0..2, (3, L)
    # Frames are distinct, so three valid samples make the system regular.
    coeffs = np.linalg.solve(normal, rhs.T[..., np.newaxis])[..., 0]
    return coeffs[:, 0], coeffs[:, 1], coeffs[:, 2]


#: Indices of the parabola's normal matrix into the moments Σ t^k: entry (i, j) is k = i + j.
_HANKEL = np.add.outer(np.arange(3), np.arange(3))


def tau_rate(tau: ArrayLike, prev_tau: ArrayLike, dt_s: float) -> np.ndarray | np.float64:
    """τ̇ = (τ_k - τ_{k-1})/Δt, and 0 where either τ is not finite.

    A constant closing speed gives τ̇ = -1 exactly (τ falls by Δt per frame); constant
    deceleration that stops exactly at contact gives -0.5. A non-finite τ (nothing approaching,
    or no estimate) has no meaningful derivative, so τ̇ = 0 there, which `braking_adequate`
    reads as adequate; the hard constraint on τ itself still applies.

    Args:
        tau: τ_k [s], broadcasts with `prev_tau`.
        prev_tau: τ_{k-1} [s].
        dt_s: Δt [s], finite and > 0.

    Returns:
        τ̇ (dimensionless), float64, always finite except where finite τ differences overflow.

    Raises:
        ValueError: if `dt_s` is not finite and > 0.

    Reference: eq. (9) consumes this.
    """
    dt = _check_dt(dt_s)
    tau_k = np.asarray(tau, dtype=np.float64)
    tau_prev = np.asarray(prev_tau, dtype=np.float64)
    tau_k, tau_prev = np.broadcast_arrays(tau_k, tau_prev)
    both_finite = np.isfinite(tau_k) & np.isfinite(tau_prev)
    rate = np.zeros(tau_k.shape)
    with np.errstate(over="ignore"):  # differences near ±1e308 overflow to ±inf, their limit
        np.subtract(tau_k, tau_prev, out=rate, where=both_finite)
        np.divide(rate, dt, out=rate, where=both_finite)
    return rate[()]


def braking_adequate(tau_rate: ArrayLike) -> np.ndarray | np.bool_:
    """Whether the current deceleration avoids contact: `τ̇ >= -0.5` (eq. 9, Lee 1976).

    -0.5 itself is adequate (the closed branch of eq. 9). NaN is *not* adequate: an unknown
    rate must not be reported as safe (fail safe). Use `tau_rate` to get τ̇; it already maps
    non-finite τ to τ̇ = 0.

    Args:
        tau_rate: τ̇, scalar or array.

    Returns:
        `np.bool_` for a scalar, else a bool array of the same shape.

    Reference: eq. (9).
    """
    rate = np.asarray(tau_rate, dtype=np.float64)
    # A comparison with NaN is False, which is exactly the fail-safe answer.
    return (rate >= BRAKING_TAU_RATE_THRESHOLD)[()]


@dataclass(frozen=True)
class LabelScales:
    """Per-label image measurements of one label image, each an (L,) array indexed by label id.

    Label 0 ("nothing") and labels absent from the image have `area_px == 0`, NaN extents and
    all edge flags False. The arrays are read-only.

    Extents come from second moments of the pixel coordinates. For a label covering rows with
    variance var_r (pixel centres), `height_px = sqrt(12*var_r + 1)`, and likewise `width_px`
    from the columns. Why:
    - It is EXACTLY the row count h for every shape that covers h consecutive rows with the
      same number of pixels in each (a rectangle, or one sheared or shifted horizontally row by
      row): the variance of h consecutive integers is (h² - 1)/12. The `+ 1` undoes the pixel
      sampling: a continuous span of length h has variance h²/12, its pixel centres 1/12 less.
      It is not the bounding extent for other shapes: a vertically sheared shape adds the
      spread of its column centres, and an L counts its mass, not its box (see the tests).
    - It scales ∝ 1/Z for a planar face parallel to the image plane: rows are cy - f*Y/Z, so
      their standard deviation is f*std(Y)/Z. For the faces above it is exact whenever the
      rendered span is a whole number of pixels; for others the constant factor between it and
      the bounding extent cancels in τ = s/ṡ (which only needs s ∝ 1/Z) up to the pixel-sampling
      term, i.e. to sub-pixel accuracy.
    - It varies smoothly (sub-pixel) as a shape grows instead of in whole-pixel steps, which
      matters because ṡ is a small difference of two scales, and it costs three bincounts.
    The report says "maximum extent"; min/max per label cannot be had from bincount, and the
    rotation-invariant variant (largest eigenvalue of the 2x2 covariance) would mix in the
    width, which edge clipping corrupts (see `scale_px`).

    Attributes:
        area_px: int64 pixel count.
        height_px: float64 vertical extent [px], see above; NaN if the label is absent.
        width_px: float64 horizontal extent [px]; NaN if the label is absent.
        touches_left: bool, the label has a pixel in column 0.
        touches_right: bool, the label has a pixel in the last column.
        touches_top: bool, the label has a pixel in row 0.
        touches_bottom: bool, the label has a pixel in the last row.
        center_col_px: float64 mean column of the label's pixel centres (column c has its
            centre at c + 0.5, the camera's convention); NaN if the label is absent. The
            pipeline turns it into the label's bearing.
        center_row_px: float64 mean row coordinate of the label's pixel centres (row r has
            its centre at r + 0.5); NaN if the label is absent. With `height_px` it gives the
            bottom edge, where an object stands on the ground (`bottom_row_px`).
    """

    area_px: np.ndarray
    height_px: np.ndarray
    width_px: np.ndarray
    touches_left: np.ndarray
    touches_right: np.ndarray
    touches_top: np.ndarray
    touches_bottom: np.ndarray
    center_col_px: np.ndarray
    center_row_px: np.ndarray

    def __post_init__(self) -> None:
        n_labels = np.shape(self.area_px)
        for spec in fields(self):
            value = getattr(self, spec.name)
            if np.ndim(value) != 1 or np.shape(value) != n_labels:
                raise ValueError(
                    f"{spec.name} must be a 1-D array of shape {n_labels}, got "
                    f"shape {np.shape(value)}"
                )

    @property
    def num_labels(self) -> int:
        """L, the number of label ids covered (max label id + 1)."""
        return int(self.area_px.shape[0])

    @property
    def scale_px(self) -> np.ndarray:
        """The scale s used for τ: the vertical extent `height_px`.

        Vertical, because an object entering or leaving the image at the left or right edge
        changes its visible width without approaching (so width would report a false τ),
        whereas for a vehicle on flat ground the height only changes when the object approaches
        or is cut by the top/bottom image edge, which `touches_top`/`touches_bottom` report.
        """
        return self.height_px

    @property
    def bottom_row_px(self) -> np.ndarray:
        """The row coordinate of each label's bottom edge: `center_row_px + height_px / 2`.

        Exact for a label that covers the same columns in every row it spans (an upright object
        seen from a level camera); NaN where the label is absent.
        """
        bottom: np.ndarray = self.center_row_px + 0.5 * self.height_px
        return bottom


def _extent_px(area: np.ndarray, total: np.ndarray, total_sq: np.ndarray) -> np.ndarray:
    """sqrt(12*var + 1) per label from counts, sums and sums of squares; NaN where area is 0."""
    extent = np.full(area.shape, np.nan)
    present = area > 0
    n = area[present].astype(np.float64)
    mean = total[present] / n
    # Rounding can push a zero variance (single row) slightly negative.
    var = np.maximum(total_sq[present] / n - mean * mean, 0.0)
    extent[present] = np.sqrt(12.0 * var + 1.0)
    return extent


def _edge_flags(edge_labels: np.ndarray, n_labels: int) -> np.ndarray:
    flags = np.zeros(n_labels, dtype=bool)
    flags[edge_labels] = True
    flags[0] = False
    return flags


@dataclass(frozen=True)
class LabelRuns:
    """A label image as horizontal runs of equal labels, in row-major order.

    Every pixel belongs to exactly one run and every run lies in one row, so a per-label table
    `t` becomes the image `np.repeat(t[labels], lengths).reshape(shape)`: the runs are a
    lossless encoding of the image. Rendered scenes have a few runs per object per row (about
    600 to 2 200 at 640x480 for 1 to 1000 crowd agents), against 307 200 pixels.

    Attributes:
        shape: (H, W) of the image.
        rows: (R,) int64 row of each run.
        cols: (R,) int64 first column of each run.
        lengths: (R,) int64 pixel count of each run (>= 1; they sum to H*W).
        labels: (R,) label of each run (intp once checked, see `measure_label_runs`).
    """

    shape: tuple[int, int]
    rows: np.ndarray
    cols: np.ndarray
    lengths: np.ndarray
    labels: np.ndarray

    def band(self, rows: slice) -> LabelRuns:
        """The runs of the image rows `rows` (a slice with step 1 inside the image)."""
        start, stop = np.searchsorted(self.rows, [rows.start, rows.stop])
        part = slice(int(start), int(stop))
        return LabelRuns(
            (rows.stop - rows.start, self.shape[1]),
            self.rows[part] - rows.start,
            self.cols[part],
            self.lengths[part],
            self.labels[part],
        )

    def gather(self, table: np.ndarray) -> np.ndarray:
        """The image `table[..., label image]`, built run by run (a fresh array).

        `table` is (L,) or (C, L); the result is (H, W) or (C, H, W), one contiguous block.
        """
        values = table[..., self.labels]
        return np.repeat(values, self.lengths, axis=-1).reshape(*table.shape[:-1], *self.shape)


#: Label dtypes that `cv2.compare` takes (OpenCV depths 8U, 8S, 16U, 16S, 32S).
_CV_COMPARABLE = frozenset(np.dtype(t) for t in (np.uint8, np.int8, np.uint16, np.int16, np.int32))


def label_runs(image: np.ndarray) -> LabelRuns:
    """The horizontal runs of a non-empty 2-D integer image (values are not checked).

    `labels` of the result has the image's dtype; callers cast it to intp once the values are
    known to be small and non-negative.
    """
    height_px, width_px = image.shape
    flat = np.ascontiguousarray(image).ravel()
    # One comparison of every pixel with its left neighbour, over the flattened image so that
    # the pass is contiguous; the comparisons across a row boundary are then overwritten with
    # the row starts. This and the scan for the marks are the only full-frame work.
    marks = np.empty(flat.size, dtype=np.uint8)
    grid = marks.reshape(height_px, width_px)
    if flat.dtype in _CV_COMPARABLE and flat.size > 1:
        # OpenCV's compare and findNonZero take 50 µs at 640x480 where numpy's not_equal and
        # flatnonzero take 95 µs (benchmarks/RESULTS.md); findNonZero also yields rows and
        # columns directly, in row-major order.
        changed = cv2.compare(flat[1:], flat[:-1], cv2.CMP_NE, dst=marks[1:])
        if changed is not marks[1:] and not np.shares_memory(changed, marks):
            marks[1:] = changed.ravel()  # the binding did not write in place
        grid[:, 0] = 1
        points = cv2.findNonZero(grid).reshape(-1, 2)  # (x, y) pairs; OpenCV 4 adds an axis
        cols = points[:, 0].astype(np.int64)
        rows = points[:, 1].astype(np.int64)
        first = rows * width_px + cols
    else:
        np.not_equal(flat[1:], flat[:-1], out=marks[1:].view(bool))
        grid[:, 0] = 1
        first = np.flatnonzero(marks)
        rows = first // width_px
        cols = first - rows * width_px
    lengths = np.empty_like(first)  # np.diff(first, append=H*W) without its overhead
    np.subtract(first[1:], first[:-1], out=lengths[:-1])
    lengths[-1] = height_px * width_px - first[-1]
    return LabelRuns((height_px, width_px), rows, cols, lengths, flat[first])


def run_column_sums(first: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Σ c and Σ c² over each run's columns c = first .. first + n - 1 (float64 arrays).

    Closed forms of arithmetic series: n·a + n(n-1)/2 and n·a² + a·n(n-1) + (n-1)n(2n-1)/6
    (n(n-1)(2n-1) is a multiple of 6: the quotient is exact). With `first` a multiple of 1/2
    and the sums below 2**50, every intermediate is exact in float64, so totals over runs are
    the per-pixel sums in any order of summation.
    """
    tri = n * (n - 1.0)
    total = n * first
    total += 0.5 * tri
    squares = first * first
    squares *= n
    squares += first * tri
    squares += tri * (2.0 * n - 1.0) / 6.0
    return total, squares


def _run_extents(
    runs: LabelRuns, n_labels: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Area, height, width and mean column and row centres per label (see `LabelScales`) from
    the runs.

    The per-run counts, sums and sums of squares of the pixel coordinates are integers (closed
    forms of arithmetic series), taken from the integer image centre like the per-pixel
    definition, and computed exactly in float64 (every intermediate is an integer below 2**53).
    Every partial sum of the bincounts is then exact too, so the totals are exactly the
    per-pixel sums, in any order of summation, and the extents are bit-identical to summing
    pixel by pixel. Runs of label 0 ("nothing") are skipped.
    """
    height_px, width_px = runs.shape
    objects = runs.labels != 0
    labels = runs.labels[objects]
    n = runs.lengths[objects].astype(np.float64)
    row = runs.rows[objects] - float(height_px // 2)
    col = runs.cols[objects] - float(width_px // 2)
    col_sum, col_sq_sum = run_column_sums(col, n)
    row_sum = n * row
    row_sq_sum = row_sum * row

    def per_label(weights: np.ndarray) -> np.ndarray:
        return np.bincount(labels, weights=weights, minlength=n_labels)

    area = per_label(n).astype(np.int64)
    row_total = per_label(row_sum)
    height = _extent_px(area, row_total, per_label(row_sq_sum))
    col_total = per_label(col_sum)
    width = _extent_px(area, col_total, per_label(col_sq_sum))
    return (
        area,
        height,
        width,
        _center_px(area, col_total, width_px // 2),
        _center_px(area, row_total, height_px // 2),
    )


def _center_px(area: np.ndarray, total: np.ndarray, origin: int) -> np.ndarray:
    """Mean pixel centre per label from counts and coordinate sums taken from `origin`."""
    center = np.full(area.shape, np.nan)
    present = area > 0
    center[present] = total[present] / area[present] + (origin + 0.5)
    return center


def measure_label_scales(labels: ArrayLike, *, max_label: int | None = None) -> LabelScales:
    """Measure area, extents and edge contact of every label in one pass over a label image.

    Costs one comparison pass over the H*W pixels (the image as horizontal runs of equal
    labels) plus O(runs + L) work, independent of how many labels are present: no loop over
    labels, nothing of size L*H or L*W. The sums are exact, so the result is identical to
    accumulating every pixel's coordinates.

    Args:
        labels: (H, W) integer label image (uint16 in the pipeline), 0 = nothing, values >= 0.
        max_label: the largest label id to report; L = max_label + 1. Fixing it keeps the
            output shape stable from frame to frame. Default: the image's largest label.

    Returns:
        LabelScales with (L,) arrays; see its docstring for the extent definition.

    Raises:
        ValueError: if `labels` is not a 2-D integer array, holds a negative value or one above
            `max_label`, or `max_label` is negative.
    """
    return measure_label_runs(labels, max_label=max_label)[0]


def measure_label_runs(
    labels: ArrayLike, *, max_label: int | None = None
) -> tuple[LabelScales, LabelRuns | None]:
    """`measure_label_scales` and the runs it was computed from (None for an empty image)."""
    image = np.asarray(labels)
    if image.ndim != 2:
        raise ValueError(f"labels must be a 2-D (H, W) array, got shape {image.shape}")
    if not np.issubdtype(image.dtype, np.integer):
        raise ValueError(f"labels must have an integer dtype, got {image.dtype}")
    runs = label_runs(image) if image.size else None
    # Every value of the image is the label of some run, so the runs give its min and max.
    values = image.ravel()[:0] if runs is None else runs.labels
    image_max = int(values.max()) if values.size else 0
    if values.size and int(values.min()) < 0:
        raise ValueError(f"labels must be >= 0, got {int(values.min())}")
    if max_label is None:
        n_labels = image_max + 1
    else:
        if isinstance(max_label, bool) or int(max_label) != max_label or max_label < 0:
            raise ValueError(f"max_label must be an integer >= 0, got {max_label!r}")
        if image_max > max_label:
            raise ValueError(f"labels holds label {image_max} > max_label={max_label}")
        n_labels = int(max_label) + 1

    if runs is not None:
        if not np.can_cast(runs.labels.dtype, np.intp):
            # bincount and indexing take intp (uint64 does not cast safely); the values were
            # checked to be small and non-negative above.
            runs = replace(runs, labels=runs.labels.astype(np.intp))
        area, height, width, center, center_row = _run_extents(runs, n_labels)
        touches = [
            _edge_flags(image[:, 0], n_labels),
            _edge_flags(image[:, -1], n_labels),
            _edge_flags(image[0, :], n_labels),
            _edge_flags(image[-1, :], n_labels),
        ]
    else:
        area = np.zeros(n_labels, dtype=np.int64)
        height = np.full(n_labels, np.nan)
        width = np.full(n_labels, np.nan)
        touches = [np.zeros(n_labels, dtype=bool) for _ in range(4)]
        center = np.full(n_labels, np.nan)
        center_row = np.full(n_labels, np.nan)

    arrays = [area, height, width, *touches, center, center_row]
    for array in arrays:
        array.flags.writeable = False
    return LabelScales(*arrays), runs


def with_span_heights(scales: LabelScales, labels: np.ndarray, span: np.ndarray) -> LabelScales:
    """`scales` with each label's height and row centre measured from sub-pixel column spans.

    `span` (W, 2) holds, per column, the top and bottom row coordinate of the one object seen
    in that column (`Frame.column_span_px`): what the column moments of a soft segmentation
    mask give, the pixels at the object's top and bottom edge partly covered. The height is
    the continuous analogue of `LabelScales.height_px`: sqrt(12·var) of the row coordinate over
    the label's area, each column a uniform span [t, b] (weight b − t, mean (t + b)/2,
    variance (b − t)²/12). It is exactly b − t for equal spans, at any sub-pixel position,
    where the whole-pixel extent moves in steps of one row; that step noise was most of the τ
    error (head_on seeds 0-7: median 6.7 % → 3.0 %). A column belongs to the label painted at
    its span's middle row (the renderer paints one object per column). Labels without a span
    keep their whole-pixel height and row centre; the other fields are unchanged.
    """
    top, bottom = span[:, 0], span[:, 1]
    with np.errstate(invalid="ignore"):
        ok = bottom > top  # False for NaN rows
    # The label painted at each span's middle row: O(W), where a column maximum reads every
    # pixel. A span of a pixel or more paints that row; a shorter one may paint none (skipped).
    middle = np.floor(0.5 * (top + bottom), where=ok, out=np.zeros(top.shape))
    rows = np.clip(middle, 0, labels.shape[0] - 1).astype(np.intp)
    column_label = labels[rows, np.arange(labels.shape[1])].astype(np.intp)
    ok &= column_label > 0
    count = scales.area_px.shape[0]
    ok &= column_label < count
    length = (bottom - top)[ok]
    mid = 0.5 * (top + bottom)[ok]
    label = column_label[ok]
    s0 = np.bincount(label, weights=length, minlength=count)
    s1 = np.bincount(label, weights=length * mid, minlength=count)
    s2 = np.bincount(label, weights=length * (length * length / 12.0 + mid * mid), minlength=count)
    has = (s0 > 0) & (scales.area_px > 0)
    mean = np.divide(s1, s0, out=np.zeros(count), where=has)
    var = np.divide(s2, s0, out=np.zeros(count), where=has) - mean * mean
    height = np.where(has, np.sqrt(np.maximum(12.0 * var, 0.0)), scales.height_px)
    center_row = np.where(has, mean, scales.center_row_px)
    height.flags.writeable = False
    center_row.flags.writeable = False
    return replace(scales, height_px=height, center_row_px=center_row)
