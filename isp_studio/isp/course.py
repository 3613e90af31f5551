"""Which objects are on a collision course, from the image alone.

Algorithm 2 limits the acceleration by the hazards around the *chosen* column. An object that
crosses the path on a collision course keeps a constant bearing off the path until contact
("constant bearing, decreasing range"), so it never darkens the chosen column and the report's
controller drives on into it. This module finds such objects with image quantities only.

For an object at normalised image coordinate u = tan θ with angular half-width a (both in
units of the focal length) and time to contact τ, its lateral offset L = u·Z and its half
width r = a·Z give, at contact (Z → 0 after τ), the miss distance L_c = L + L̇·τ. Dividing by
r and using Ż/Z = −1/τ:

    m = L_c / r = τ · u̇ / a

where u̇ is the image motion of the object's centre with the ego's own rotation taken out
(u̇ = (1 + u²)·φ̇, φ the bearing in a heading-stabilised frame), now rather than over the
last half second (`current_bearing_rate`).

m is the miss where the object's relative path crosses the ego's lateral axis. An object that
crosses the path at an angle comes nearer than that before or after: its relative path runs
from (L, Z) with velocity (L̇, Ż), and its closest approach to the ego is
|L_c|·|Ż|/√(L̇² + Ż²). In the same units, with L̇·τ/Z = τ·u̇ − u = a·m − u:

    c = m / √(1 + (a·m − u)²)

c = m for a static object (u̇ = u/τ) and for one on the optical axis; it is smaller for one
whose path crosses the axis ahead of the ego (`closest_approach_ratio`). |c| below
`1 + r_ego/r_obj` means contact: `course_weight` estimates r_ego/r_obj from the object's image
height (`size_ratio`) and scales `control.course_margin`, the threshold for an object as wide
as the ego, by (1 + r_ego/r_obj)/2. A static object beside the path has c = m = u/a, its
offset in its own half-widths: it passes when that exceeds the threshold. No depth is needed.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .camera import MIN_AXIS_COS, PinholeCamera
from .tau import run_column_sums

if TYPE_CHECKING:
    from .tau import LabelRuns

#: Frames over which the bearing rate is fitted (0.5 s at 30 Hz): long enough to average
#: pixel quantisation of the centroid, short enough to follow a turning object.
COURSE_WINDOW_FRAMES = 15


def band_centroids(
    band_labels: np.ndarray, *, labels: int, camera: PinholeCamera
) -> tuple[np.ndarray, np.ndarray]:
    """Per label, u = tan(bearing) of its centre column and its half-width a, in the band.

    Both are in units of the focal length; NaN for labels absent from the band. The width is
    the second-moment extent of the label's columns in the band (exact for a solid run).
    """
    flat = band_labels.ravel()
    cols = np.broadcast_to(
        np.arange(band_labels.shape[1], dtype=np.float64), band_labels.shape
    ).ravel()
    count = np.bincount(flat, minlength=labels)[:labels].astype(np.float64)
    total = np.bincount(flat, weights=cols, minlength=labels)[:labels]
    centre = cols - camera.cx_px
    total_sq = np.bincount(flat, weights=centre * centre, minlength=labels)[:labels]
    return _centroids(count, total, total_sq, labels=labels, camera=camera)


def band_centroids_of_runs(
    band_runs: LabelRuns, *, labels: int, camera: PinholeCamera
) -> tuple[np.ndarray, np.ndarray]:
    """`band_centroids` of the band's label image, from its runs: the same bits.

    The per-label pixel count, column sum and sum of squared offsets from cx come from closed
    forms per run instead of three bincounts over every band pixel. With 2·cx an integer (any
    centred camera) every term is a multiple of 1/4 far below 2**50, so every sum is exact in
    any order and equals the per-pixel one, and the rest is shared (`_centroids`);
    `tests/test_fastpath.py` compares the two. Other cameras take the per-pixel path.
    """
    cx = camera.cx_px
    if 2.0 * cx != round(2.0 * cx) or band_runs.labels.size == 0:
        return band_centroids(band_runs.gather(np.arange(labels)), labels=labels, camera=camera)
    n = band_runs.lengths.astype(np.float64)
    # Σ (c - cx) and Σ (c - cx)² per run; Σ c = Σ (c - cx) + n·cx, exact like every term.
    offset_sum, sq_sum = run_column_sums(band_runs.cols - cx, n)
    col_sum = offset_sum + n * cx
    count = np.bincount(band_runs.labels, weights=n, minlength=labels)[:labels]
    total = np.bincount(band_runs.labels, weights=col_sum, minlength=labels)[:labels]
    total_sq = np.bincount(band_runs.labels, weights=sq_sum, minlength=labels)[:labels]
    return _centroids(count, total, total_sq, labels=labels, camera=camera)


def _centroids(
    count: np.ndarray,
    total: np.ndarray,
    total_sq: np.ndarray,
    *,
    labels: int,
    camera: PinholeCamera,
) -> tuple[np.ndarray, np.ndarray]:
    """u and a per label from its band pixel count, column sum and sum of squared column
    offsets from cx (the shared end of `band_centroids` and `band_centroids_of_runs`)."""
    present = count > 0
    mean = np.full(labels, np.nan)
    mean[present] = total[present] / count[present]
    var = np.zeros(labels)
    offset = mean[present] - camera.cx_px
    var[present] = np.maximum(total_sq[present] / count[present] - offset * offset, 0.0)
    width_px = np.where(present, np.sqrt(12.0 * var + 1.0), np.nan)
    u = (camera.cx_px - (mean + 0.5)) / camera.fx_px
    half_width = width_px / (2.0 * camera.fx_px)
    u[0] = half_width[0] = np.nan  # label 0 is "nothing"
    return u, half_width


def bearing_rate(history: np.ndarray, dt_s: float) -> np.ndarray:
    """Least-squares slope [rad/s] of each column of a (K, L) bearing history (NaN gaps).

    Bearings are taken relative to the newest sample and wrapped into (−π, π], so a history
    across the ±π seam is continuous. NaN where the newest sample or two samples are missing.

    The slope is the rate at the middle of the window, which lags an object closing in: see
    `current_bearing_rate`, which the collision-course test uses.
    """
    valid = ~np.isnan(history)
    rel = np.angle(np.exp(1j * (np.where(valid, history, 0.0) - history[-1])))
    return _slope(rel, valid, dt_s)


def current_bearing_rate(
    history: np.ndarray, heading_rad: float, tau_s: np.ndarray, dt_s: float
) -> np.ndarray:
    """(L,) the heading-stabilised bearing rate φ̇ [rad/s] of each label *now*, from a (K, L)
    history of its bearings (`atan(u) + heading`, NaN gaps) and its τ.

    The slope of the bearings (`bearing_rate`) is the rate at the middle of the window, K/2
    frames ago. An object closing in turns faster and faster (one passing the path at φ̇ =
    φ/τ grows by about 2/τ per second), so that slope fell short of the rate now: by 12 % for
    τ = 4 s with the 0.5 s window, and by 7-16 % over whole crossing runs. The predicted miss
    came out too small, and objects that pass at 1.6 m were braked for as if on course.

    This rate has no lag under a constant relative velocity. In the current orientation
    (heading ψ), the object's lateral offset L_j and depth Z_j at frame j move linearly in
    time, and Z_j/Z_now = 1 + age_j/τ. So q_j = u_j·(1 + age_j/τ) = L_j/Z_now, with
    u_j = tan(φ_j − ψ), is linear in time: its least-squares slope q̇ = L̇/Z_now is unbiased
    wherever the window sits. Then u̇ = L̇/Z − L·Ż/Z² = q̇ + u/τ, and φ̇ = u̇/(1 + u²).

    NaN where the newest sample or two usable samples are missing (a sample within
    `MIN_AXIS_COS` of perpendicular to the axis is not usable), or where τ is not in
    (0, inf): such an object is not approaching, and no miss is predicted for it.
    """
    count = history.shape[1]
    tau = np.asarray(tau_s, dtype=np.float64)[:count]
    valid = ~np.isnan(history)
    # Wrapped, so that a history across the ±π seam is continuous.
    rel = np.angle(np.exp(1j * (np.where(valid, history, 0.0) - float(heading_rad))))
    valid &= np.cos(rel) >= MIN_AXIS_COS
    approaching = np.isfinite(tau) & (tau > 0.0)
    valid &= approaching
    u = np.tan(rel)
    # A τ near 0 (a subnormal) or a frame interval near the float range overflows the depth
    # ratio and the rate to ±inf or NaN: no finite rate, so no miss is predicted (`miss_ratio`
    # needs a finite one).
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        age = (history.shape[0] - 1 - np.arange(history.shape[0], dtype=np.float64)) * dt_s
        depth = 1.0 + age[:, np.newaxis] / tau  # only read where approaching (`valid`)
        q_dot = _slope(np.where(valid, u * depth, 0.0), valid, dt_s)
        u_now = u[-1]
        rate: np.ndarray = (q_dot + u_now / tau) / (1.0 + u_now * u_now)
    return rate


def _slope(values: np.ndarray, valid: np.ndarray, dt_s: float) -> np.ndarray:
    """Least-squares slope per unit time of each column of (K, L) `values` over its `valid`
    samples, one frame `dt_s` apart; NaN where the newest sample or two samples are missing."""
    n_frames, n_labels = values.shape
    n = valid.sum(axis=0)
    fit = valid[-1] & (n >= 2)
    slope = np.full(n_labels, np.nan)
    if not fit.any():
        return slope
    v = valid[:, fit]
    t = (np.arange(n_frames, dtype=np.float64) - (n_frames - 1))[:, np.newaxis]
    t_mean = np.where(v, t, 0.0).sum(axis=0) / n[fit].astype(np.float64)
    t_dev = np.where(v, t - t_mean, 0.0)
    slope[fit] = (t_dev * np.where(v, values[:, fit], 0.0)).sum(axis=0)
    slope[fit] /= (t_dev * t_dev).sum(axis=0) * dt_s
    return slope


def miss_ratio(
    tau_s: np.ndarray, u: np.ndarray, half_width: np.ndarray, stabilised_rate: np.ndarray
) -> np.ndarray:
    """m = τ·u̇/a per label (see the module docstring); NaN where any input is missing.

    Only approaching objects (0 < τ < inf) get a value.
    """
    m = np.full(tau_s.shape, np.nan)
    ok = (
        np.isfinite(tau_s)
        & (tau_s > 0)
        & np.isfinite(u)
        & np.isfinite(half_width)
        & (half_width > 0)
        & np.isfinite(stabilised_rate)
    )
    u_dot = (1.0 + u[ok] ** 2) * stabilised_rate[ok]
    m[ok] = tau_s[ok] * u_dot / half_width[ok]
    return m


def closest_approach_ratio(
    tau_s: np.ndarray, u: np.ndarray, half_width: np.ndarray, stabilised_rate: np.ndarray
) -> np.ndarray:
    """c = m/√(1 + (a·m − u)²) per label: the closest approach of the object's relative path
    to the ego in the object's half-widths (the module docstring). NaN where `miss_ratio` is.

    Equal to m for static objects and objects on the axis; smaller in size for an object
    whose path crosses the ego's axis ahead, so a person walking across the ego's path at an
    angle counts by how near it comes, not by where it is once level with the ego.
    """
    m = miss_ratio(tau_s, u, half_width, stabilised_rate)
    with np.errstate(invalid="ignore"):  # NaN rows stay NaN
        closest: np.ndarray = m / np.hypot(1.0, half_width * m - u)
    return closest


#: The course weight falls from 1 to 0 while the predicted closest approach |c| goes from
#: margin·(1 − COURSE_SOFTNESS) to margin·(1 + COURSE_SOFTNESS): it is a noisy
#: image measurement, and an on/off test of it against the margin flickered from frame to frame
#: (full brake, full throttle, full brake at 30 Hz) and could flip on the last bit.
COURSE_SOFTNESS = 0.25


#: The height of a typical object [m] (a standing person; cars and boxes are 1.5 m, poles 2 m):
#: with it an object's image height gives the ego's half-width in the object's own half-widths
#: (`size_ratio`) without any depth.
TYPICAL_OBJECT_HEIGHT_M = 1.7


def size_ratio(
    height_px: np.ndarray, half_width: np.ndarray, *, fx_px: float, ego_radius_m: float
) -> np.ndarray:
    """ρ = r_ego / r_obj per label, estimated from the image: (r_ego/H)·(h/a).

    An object of height H at depth Z spans h = H·f/Z pixels and half-width a = r_obj/Z (focal
    units), so r_ego/r_obj = (r_ego/H)·(h/f)/a for any Z. H is not measurable from one camera;
    `TYPICAL_OBJECT_HEIGHT_M` stands in for it (a person gives 1.4, a car 0.55 and a pole 4.7
    with the default ego). NaN where either extent is missing or the half-width is 0.
    """
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = (ego_radius_m / TYPICAL_OBJECT_HEIGHT_M) * (height_px / fx_px) / half_width
    return np.where(np.isfinite(ratio) & (half_width > 0), ratio, np.nan)


#: The ego's share of an object's closing speed (`ego_share`) over which braking for it
#: ramps in (`braking_share`): none at or below the first, all of it at or above the second.
#: A static object, or one the ego follows, has a share of 1 up to the noise of τ and of the
#: ground-contact depth (a few per cent); an oncoming one at the ego's own speed, 0.5.
BRAKING_SHARE_RAMP = (0.25, 0.75)


def ego_share(
    tau_s: np.ndarray,
    bottom_row: np.ndarray,
    speed_mps: float,
    *,
    camera: PinholeCamera,
    mount_height_m: float,
) -> np.ndarray:
    """(L,) the ego's own part of each object's closing speed, σ = v·τ/Z, clipped to [0, 1].

    Z is the object's depth where it stands on the ground, from the row of its bottom edge:
    Z = fx·h/(v_bottom − cy) for a camera `mount_height_m` = h above flat ground. Its closing
    speed is Z/τ, and the ego contributes its odometry speed v. σ is 1 for a static object and
    for one the ego catches up with (the lead vehicle of `follow`, clipped), and falls towards 0
    as the object's own approach takes over: a car coming at a standing ego has σ = 0, and
    braking cannot keep it away. NaN where unknown (no τ, no bottom edge below the horizon).
    """
    tau = np.asarray(tau_s, dtype=np.float64)
    below = np.asarray(bottom_row, dtype=np.float64) - camera.cy_px
    with np.errstate(invalid="ignore", divide="ignore"):
        share = float(speed_mps) * tau * below / (camera.fx_px * mount_height_m)
        known = np.isfinite(share) & (tau > 0) & (below > 0)
    return np.where(known, np.clip(share, 0.0, 1.0), np.nan)


def braking_share(share: np.ndarray) -> np.ndarray:
    """(L,) in [0, 1]: how much of the collision-course cap an object with ego share `share`
    gets, linear over `BRAKING_SHARE_RAMP`; 1 where the share is unknown (NaN)."""
    lo, hi = BRAKING_SHARE_RAMP
    ramp: np.ndarray = np.clip((np.nan_to_num(share, nan=1.0) - lo) / (hi - lo), 0.0, 1.0)
    return ramp


def course_weight(
    tau_s: np.ndarray,
    u: np.ndarray,
    half_width: np.ndarray,
    stabilised_rate: np.ndarray,
    *,
    margin: float,
    size: np.ndarray | None = None,
) -> np.ndarray:
    """(L,) in [0, 1]: how surely each object is on a collision course with the ego's path.

    Contact happens when the closest approach is below r_obj + r_ego, i.e. |c| < 1 + ρ with
    ρ = r_ego/r_obj (`size_ratio`; 1 when `size` is None or NaN). The threshold per object is
    M = margin·(1 + ρ)/2: `margin` itself for an object as wide as the ego, more for a narrow
    one (a person, a pole), less for a wide one (a car). The weight is 1 where |c|
    (`closest_approach_ratio`) is at most M·(1 − COURSE_SOFTNESS), 0 where it is at least
    M·(1 + COURSE_SOFTNESS), linear between (`weight_of_miss`); 0 for objects that are not
    approaching or not measured, and everywhere when `margin` is 0. Continuous in every input,
    so a last-bit change moves it by as little.

    Objects in the path now count too: the pipeline applies their cap to the chosen command, so
    an obstacle ahead slows the ego while the field steers it around.
    """
    closest = closest_approach_ratio(tau_s, u, half_width, stabilised_rate)
    if margin <= 0.0:
        return np.zeros(closest.shape)
    threshold = np.full(closest.shape, float(margin))
    if size is not None:
        threshold *= 0.5 * (1.0 + np.nan_to_num(size, nan=1.0))
    return weight_of_miss(closest, threshold)


def weight_of_miss(miss: np.ndarray, threshold: np.ndarray) -> np.ndarray:
    """clip((hi − |miss|)/(hi − lo), 0, 1) with lo, hi = threshold·(1 ∓ COURSE_SOFTNESS);
    0 where `miss` is NaN (not measured). `threshold` must be > 0."""
    distance = np.abs(np.nan_to_num(miss, nan=np.inf))
    lo, hi = threshold * (1.0 - COURSE_SOFTNESS), threshold * (1.0 + COURSE_SOFTNESS)
    weight: np.ndarray = np.clip((hi - distance) / (hi - lo), 0.0, 1.0)
    return weight


def on_collision_course(
    tau_s: np.ndarray,
    u: np.ndarray,
    half_width: np.ndarray,
    stabilised_rate: np.ndarray,
    *,
    margin: float,
    size: np.ndarray | None = None,
) -> np.ndarray:
    """(L,) bool: the objects with a course weight above 0 (`course_weight`), for display."""
    weight = course_weight(tau_s, u, half_width, stabilised_rate, margin=margin, size=size)
    return weight > 0.0
