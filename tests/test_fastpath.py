"""The fast pipeline equals the straightforward per-pixel computation, bit for bit.

`run_pipeline` works per label and per run (C_h once per label, images filled run by run, the
fields wrapped without re-validation, cached camera constants, a rate-free C_s in the
controller). The references here do it the plain way: measure every pixel, build the τ image,
apply C_h to every pixel, round it into a field with `ISPField`'s rules and validate it with the
public constructor, cut the band, and run Algorithms 1 and 2 column by column with the public
`soft_constraint`. Inputs are random label images (noise, blocks, 2.5-D columns) and random
per-label τ and τ̇ that include -inf, +inf, NaN, the ends of the hard range, values a hair
outside it (whose potentials and rates overflow float32) and huge or tiny magnitudes, under
random parameters. Every intermediate, profile and the command must be identical.

pytest runs with warnings as errors, so a fast path that slipped into `inf - inf` fails here too.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import isp_studio.isp.pipeline as pipeline_module
from isp_studio.isp.camera import PinholeCamera
from isp_studio.isp.control import (
    _soft_potential,
    band_rows,
    erode_profile,
    erosion_width_px,
    reduce_band,
    yaw_decay_weights,
)
from isp_studio.isp.course import band_centroids
from isp_studio.isp.field import ISPField
from isp_studio.isp.frame import Frame
from isp_studio.isp.params import ControlParams, Params, PerceptionParams, from_flat, spec_of
from isp_studio.isp.pipeline import _band_centroids, estimate_tau, initial_state, run_pipeline
from isp_studio.isp.tau import _label_runs, braking_adequate, measure_label_scales
from isp_studio.isp.transforms import ShapeParams, hard_constraint, soft_constraint

DT_S = 1.0 / 30.0
SCALE_FIELDS = (
    "area_px",
    "height_px",
    "width_px",
    "touches_left",
    "touches_right",
    "touches_top",
    "touches_bottom",
)


def assert_identical(actual, expected, what: str = "") -> None:
    """Same dtype, shape and bits (NaN where NaN, and the sign of every zero)."""
    actual, expected = np.asarray(actual), np.asarray(expected)
    assert actual.dtype == expected.dtype, f"{what}: dtype {actual.dtype} != {expected.dtype}"
    assert actual.shape == expected.shape, f"{what}: shape {actual.shape} != {expected.shape}"
    same = np.ascontiguousarray(actual).view(np.uint8) == np.ascontiguousarray(expected).view(
        np.uint8
    )
    assert same.all(), f"{what}: {actual!r} != {expected!r}"


# -- random inputs -----------------------------------------------------------------------------


def random_labels(rng: np.random.Generator, height: int, width: int, n_labels: int) -> np.ndarray:
    """A uint16 label image: per-pixel noise, blocks, or 2.5-D columns (one run per column)."""
    kind = rng.integers(3)
    if kind == 0:
        labels = rng.integers(0, n_labels, (height, width))
        labels[rng.random((height, width)) < 0.5] = 0
    elif kind == 1:
        labels = np.zeros((height, width), dtype=np.int64)
        for label in rng.integers(1, n_labels, rng.integers(1, 8)):
            top, left = rng.integers(0, height), rng.integers(0, width)
            labels[top : top + rng.integers(1, height + 1), left : left + rng.integers(1, 20)] = (
                label
            )
    else:
        labels = np.zeros((height, width), dtype=np.int64)
        column_labels = rng.integers(0, n_labels, width)
        column_labels = np.repeat(column_labels[:: max(1, width // 6)], max(1, width // 6))
        for col in range(width):
            top = rng.integers(0, height)
            labels[top : top + rng.integers(1, height + 1), col] = column_labels[
                col % len(column_labels)
            ]
    return labels.astype(np.uint16)


def random_params(rng: np.random.Generator) -> Params:
    """Parameters drawn inside their declared bounds, every closed choice included.

    The collision-course cap (`isp.course`) is switched off: it is no part of the fast path
    (it reads the band's label image directly) and has tests of its own.
    """
    sections = {"control": ControlParams, "perception": PerceptionParams}

    def choice(section: str, name: str) -> str:
        return str(rng.choice(spec_of(sections[section], name).choices))

    range_min = float(rng.uniform(-2.0, 3.0))
    flat = {
        **Params().flat(),
        "hard.translation": float(rng.choice([0.0, rng.uniform(-5.0, 5.0)])),
        "hard.range_min": range_min,
        "hard.range_max": range_min + float(rng.choice([0.0, rng.uniform(0.0, 3.0)])),
        "hard.alpha": float(rng.uniform(0.1, 100.0)),
        "hard.beta": float(rng.choice([1.0, rng.uniform(0.05, 5.0)])),
        "soft.translation": float(rng.uniform(-5.0, 5.0)),
        "soft.alpha": float(rng.uniform(0.01, 2.0)),
        "soft.beta": float(rng.uniform(0.1, 5.0)),
        "control.k_p": float(rng.uniform(0.0, 3.0)),
        "control.k_d": float(rng.choice([0.0, rng.uniform(-2.0, 2.0)])),
        "control.horizon_frac": float(rng.uniform(0.0, 1.0)),
        "control.band_height_frac": float(rng.uniform(0.0, 0.5)),
        "control.band_reduce": choice("control", "band_reduce"),
        "control.erosion_width_frac": float(rng.choice([0.0, rng.uniform(0.0, 1.0)])),
        "control.brake_width_frac": float(rng.choice([0.0, rng.uniform(0.0, 1.0)])),
        "control.course_margin": 0.0,
        "control.erosion_edge": choice("control", "erosion_edge"),
        "control.inertia": float(rng.choice([0.0, rng.uniform(0.0, 5.0)])),
        "control.yaw_decay_left": float(rng.uniform(0.9, 1.0)),
        "control.yaw_decay_right": float(rng.uniform(0.9, 1.0)),
        "control.guidance_gain": float(rng.uniform(0.0, 3.0)),
        "control.control_set_gain": float(rng.choice([0.0, rng.uniform(0.0, 20.0)])),
        "control.accel_shape.translation": float(rng.uniform(-10.0, 2.0)),
        "control.accel_shape.alpha": float(rng.uniform(0.05, 3.0)),
        "perception.estimator": choice("perception", "estimator"),
        "perception.first_seen": choice("perception", "first_seen"),
        "perception.min_scale_px": float(rng.uniform(1.0, 4.0)),
        "camera.hfov_deg": float(rng.uniform(30.0, 150.0)),
    }
    return from_flat(flat)


def random_tau(rng: np.random.Generator, n_labels: int, hard: ShapeParams) -> np.ndarray:
    """Per-label τ: special values, the range ends and their float neighbours, random values."""
    lo, hi = hard.range_min, hard.range_max
    pool = np.array(
        [
            -np.inf, np.inf, np.nan, 0.0, -0.0, lo, hi,
            np.nextafter(lo, -np.inf), np.nextafter(hi, np.inf),
            lo - 1e-30, hi + 1e-30, hi + 1e-12, lo - 1e-7,
            1e300, -1e300, 1e-300, 5e-324,
        ]
    )  # fmt: skip
    tau = rng.uniform(-5.0, 10.0, n_labels)
    special = rng.random(n_labels) < 0.5
    tau[special] = rng.choice(pool, int(special.sum()))
    tau[0] = np.inf  # label 0 is "nothing", as estimate_tau guarantees
    return tau


def random_rate(rng: np.random.Generator, n_labels: int) -> np.ndarray:
    """Per-label τ̇: mostly finite with magnitudes up to 1e30, some 0, NaN and ±inf."""
    rate = rng.normal(size=n_labels) * 10.0 ** rng.uniform(-3.0, 30.0, n_labels)
    rate[rng.random(n_labels) < 0.2] = 0.0
    odd = rng.random(n_labels) < 0.1
    rate[odd] = rng.choice([np.nan, np.inf, -np.inf], int(odd.sum()))
    return rate


# -- the straightforward references ------------------------------------------------------------


def reference_label_scales(labels: np.ndarray) -> dict[str, np.ndarray]:
    """Per-pixel moments: one bincount pass over every pixel per sum (the original definition)."""
    height, width = labels.shape
    flat = labels.ravel().astype(np.intp)
    n_labels = int(flat.max()) + 1
    rows = np.repeat(np.arange(height, dtype=np.float64) - height // 2, width)
    cols = np.tile(np.arange(width, dtype=np.float64) - width // 2, height)
    area = np.bincount(flat, minlength=n_labels).astype(np.int64)
    area[0] = 0

    def extent(coordinate: np.ndarray) -> np.ndarray:
        total = np.bincount(flat, weights=coordinate, minlength=n_labels)
        total_sq = np.bincount(flat, weights=coordinate * coordinate, minlength=n_labels)
        out = np.full(n_labels, np.nan)
        present = area > 0
        n = area[present].astype(np.float64)
        mean = total[present] / n
        out[present] = np.sqrt(12.0 * np.maximum(total_sq[present] / n - mean * mean, 0.0) + 1.0)
        return out

    def touches(edge: np.ndarray) -> np.ndarray:
        flags = np.zeros(n_labels, dtype=bool)
        flags[edge] = True
        flags[0] = False
        return flags

    return {
        "area_px": area,
        "height_px": extent(rows),
        "width_px": extent(cols),
        "touches_left": touches(labels[:, 0]),
        "touches_right": touches(labels[:, -1]),
        "touches_top": touches(labels[0, :]),
        "touches_bottom": touches(labels[-1, :]),
    }


def reference_field(labels: np.ndarray, tau: np.ndarray, rate: np.ndarray, hard: ShapeParams):
    """C_h on every pixel of the τ image, rounded to a float32 field, validated by ISPField().

    The rounding is the field's overflow rule (module docstring of `isp.field`): a finite
    potential below float32's range becomes -inf (rate 0), a rate beyond it saturates.
    """
    potential64, rate64 = hard_constraint(tau[labels], hard, rate[labels])
    big = np.finfo(np.float32).max
    with np.errstate(over="ignore"):
        potential = potential64.astype(np.float32)
        potential_rate = rate64.astype(np.float32)
    np.clip(potential_rate, -big, big, out=potential_rate)
    potential_rate[np.isneginf(potential)] = 0.0
    return ISPField(potential, potential_rate)


def reference_reduce(band_potential, band_rate, how):
    """Per column: the first lowest pixel and its rate, or the sequential mean of the column."""
    rows, width = band_potential.shape
    potential = np.empty(width, band_potential.dtype)
    rate = np.empty(width, band_rate.dtype)
    for col in range(width):
        if how == "min":
            row = min(range(rows), key=lambda r: (band_potential[r, col], r))
            potential[col], rate[col] = band_potential[row, col], band_rate[row, col]
        else:
            # Summed from the additive identity +0.0, as numpy's mean does (so -0.0 sums to 0.0).
            total, total_rate = 0.0, 0.0
            for row in range(rows):
                total += band_potential[row, col]
                total_rate += band_rate[row, col]
            potential[col] = total / rows
            rate[col] = 0.0 if potential[col] == -np.inf else total_rate / rows
    return potential, rate


def reference_erode(potential, rate, width_px, edge):
    """Per column: the nearest lowest column of the window (left first on ties) and its rate."""
    k = width_px // 2
    pad = np.inf if edge == "open" else -np.inf
    order = sorted(range(-k, k + 1), key=lambda o: (abs(o), o))
    out, out_rate = np.empty_like(potential), np.empty_like(rate)
    n = potential.shape[0]
    for i in range(n):
        best = None
        for offset in order:
            j = i + offset
            value, value_rate = (potential[j], rate[j]) if 0 <= j < n else (pad, 0.0)
            if best is None or value < best[0]:
                best = (value, value_rate)
        out[i], out_rate[i] = best
    return out, out_rate


def reference_control(band_potential, band_rate, band_labels, tau, rate, params, camera, frame):
    """Algorithms 1 and 2 column by column with the public soft_constraint."""
    control = params.control
    accel = control.accel_shape.shape()
    soft = params.soft.shape()
    width = camera.width_px
    bearings = camera.bearings()
    weights = yaw_decay_weights(
        bearings, decay_left=control.yaw_decay_left, decay_right=control.yaw_decay_right
    )
    potential, p_rate = reference_reduce(
        band_potential * weights, band_rate * weights, control.band_reduce
    )
    window = erosion_width_px(width, erosion_width_frac=control.erosion_width_frac)
    eroded, eroded_rate = reference_erode(potential, p_rate, window, control.erosion_edge)
    # a_max comes from the (at least as wide) brake erosion.
    brake_frac = max(control.brake_width_frac, control.erosion_width_frac)
    brake_window = erosion_width_px(width, erosion_width_frac=brake_frac)
    braked, braked_rate = reference_erode(potential, p_rate, brake_window, control.erosion_edge)
    finite = np.isfinite(braked)
    u = np.zeros_like(braked)
    for col in np.flatnonzero(finite):
        u[col] = control.k_p * braked[col] + control.k_d * braked_rate[col]
    a_max = np.where(finite, soft_constraint(u, accel)[0], accel.range_min)

    theta_d = frame.desired_bearing_rad
    in_view = abs(theta_d) <= float(bearings[0]) + math.atan(0.5 / camera.fx_px)
    desired = int(camera.column_of_bearing(theta_d))
    guidance = soft_constraint(
        -control.guidance_gain * np.degrees(np.abs(bearings - theta_d)), soft
    )[0]
    control_bias = soft_constraint(control.control_set_gain * a_max, soft)[0]
    h_profile = eroded + guidance + control_bias
    finite_h = np.isfinite(h_profile)

    present = np.unique(band_labels)
    approaching = [int(lab) for lab in present if np.isfinite(tau[lab]) and tau[lab] > 0]
    adequate = True
    if approaching:
        urgent = min(approaching, key=lambda lab: (tau[lab], lab))
        adequate = bool(braking_adequate(rate[urgent]))

    if not finite_h.any():
        command = dict(
            steer_rad=0.0,
            accel=float(accel.range_min),
            column=-1,
            desired_column=desired,
            blocked=True,
            braking_adequate=adequate,
        )
        tied = finite_h
    else:
        best = max(float(h) for h in h_profile[finite_h])
        tied = finite_h & (h_profile >= best - control.inertia)
        candidates = np.flatnonzero(tied)
        chosen = int(min(candidates, key=lambda c: (abs(c - desired), -h_profile[c], c)))
        steer = float(bearings[chosen])
        if in_view and tied[desired]:
            chosen, steer = desired, float(theta_d)
        command = dict(
            steer_rad=steer,
            accel=min(max(float(frame.desired_accel), accel.range_min), float(a_max[chosen])),
            column=chosen,
            desired_column=desired,
            blocked=False,
            braking_adequate=adequate,
        )
    profiles = {
        "band_potential": potential, "band_rate": p_rate, "eroded_potential": eroded,
        "eroded_rate": eroded_rate, "a_max": a_max, "guidance_bias": guidance,
        "control_set_bias": control_bias, "h_profile": h_profile, "tied": tied,
    }  # fmt: skip
    return profiles, command


def assert_matches_reference(out, labels, tau, rate, params, frame, *, full: bool) -> None:
    """Every intermediate of `out` equals the per-pixel reference computed from (τ, τ̇)."""
    height, width = labels.shape
    hard = params.hard.shape()
    field = reference_field(labels, tau, rate, hard)
    potential64, rate64 = hard_constraint(tau, hard, rate)
    assert_identical(out.hard_potential, potential64, "hard_potential")
    assert_identical(out.hard_rate, rate64, "hard_rate")
    if full:
        assert out.hard_field is not None
        assert_identical(out.hard_field.potential, field.potential, "hard_field.potential")
        assert_identical(out.hard_field.rate, field.rate, "hard_field.rate")
        assert not out.hard_field.potential.flags.writeable
    else:
        assert out.hard_field is None
    band = band_rows(
        height,
        horizon_frac=params.control.horizon_frac,
        band_height_frac=params.control.band_height_frac,
    )
    assert out.band == band
    camera = PinholeCamera.from_hfov(width, height, params.camera.hfov_deg)
    profiles, command = reference_control(
        field.potential[band], field.rate[band], labels[band], tau, rate, params, camera, frame
    )
    cset, decision = out.control_set, out.decision
    for name in ("band_potential", "band_rate", "eroded_potential", "eroded_rate", "a_max"):
        assert_identical(getattr(cset, name), profiles[name], name)
    for name in ("guidance_bias", "control_set_bias", "h_profile", "tied"):
        assert_identical(getattr(decision, name), profiles[name], name)
    assert cset.a_min == params.control.accel_shape.range_min
    for name, value in command.items():
        assert getattr(out.command, name) == value, name


# -- the tests ---------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(40))
def test_label_scales_equal_the_per_pixel_moments(seed):
    rng = np.random.default_rng(seed)
    labels = random_labels(
        rng, int(rng.integers(1, 50)), int(rng.integers(1, 70)), int(rng.choice([2, 30, 3000]))
    )
    scales = measure_label_scales(labels)
    expected = reference_label_scales(labels)
    for name in SCALE_FIELDS:
        assert_identical(getattr(scales, name), expected[name], name)


@settings(max_examples=50, deadline=None)
@given(
    height=st.integers(1, 12),
    width=st.integers(1, 12),
    seed=st.integers(0, 2**32 - 1),
    dtype=st.sampled_from([np.uint8, np.uint16, np.int32, np.uint64]),
)
def test_runs_encode_the_image_exactly(height, width, seed, dtype):
    rng = np.random.default_rng(seed)
    labels = rng.integers(0, 4, (height, width)).astype(dtype)
    runs = _label_runs(labels)
    table = rng.normal(size=(2, 4)).astype(np.float32)
    assert_identical(runs.gather(table), np.take(table, labels.astype(np.intp), axis=1))
    assert_identical(runs.gather(table[0]), np.take(table[0], labels.astype(np.intp)))
    start = int(rng.integers(0, height))
    rows = slice(start, int(rng.integers(start + 1, height + 1)))
    assert_identical(runs.band(rows).gather(table[1]), np.take(table[1], labels[rows]))
    assert measure_label_scales(labels).num_labels == int(labels.max()) + 1


@pytest.mark.parametrize("seed", range(60))
@pytest.mark.parametrize("full", [True, False])
def test_fields_and_control_equal_the_per_pixel_computation(seed, full, monkeypatch):
    rng = np.random.default_rng(seed)
    params = random_params(rng)
    height, width = int(rng.integers(1, 40)), int(rng.integers(1, 64))
    labels = random_labels(rng, height, width, int(rng.choice([3, 20, 300])))
    # Replace the estimator's τ and τ̇ by random ones (its next state is kept): what follows
    # is the fast path from the per-label τ on.
    estimate = pipeline_module.estimate_tau
    injected: dict[str, np.ndarray] = {}

    def random_estimate(scales, state, params, *, dt_s):
        _, _, next_state = estimate(scales, state, params, dt_s=dt_s)
        size = next_state.tau_s.shape[0]
        injected["tau"] = random_tau(rng, size, params.hard.shape())
        injected["rate"] = random_rate(rng, size)
        return injected["tau"], injected["rate"], next_state

    monkeypatch.setattr(pipeline_module, "estimate_tau", random_estimate)
    frame = Frame(
        labels=labels,
        depth_m=np.ones(labels.shape, np.float32),
        t_s=0.0,
        dt_s=DT_S,
        desired_bearing_rad=float(rng.uniform(-4.0, 4.0)),
        desired_accel=float(rng.uniform(-1.5, 1.5)),
    )
    out = run_pipeline(frame, params, initial_state(), full=full)
    assert_matches_reference(
        out, labels, injected["tau"], injected["rate"], params, frame, full=full
    )


@pytest.mark.parametrize("seed", range(12))
def test_closed_loop_frames_equal_the_per_pixel_pipeline(seed):
    """Moving boxes over 25 frames through the real estimator, full and band-only paths."""
    rng = np.random.default_rng(1000 + seed)
    params = random_params(rng)
    height, width = int(rng.integers(8, 48)), int(rng.integers(8, 64))
    boxes = [
        (rng.uniform(0, height), rng.uniform(0, width), rng.uniform(2, 6), rng.uniform(0.2, 2))
        for _ in range(int(rng.integers(1, 6)))
    ]
    full_state = band_state = reference_state = initial_state(params.perception.window_frames)
    for k in range(25):
        labels = np.zeros((height, width), dtype=np.uint16)
        for label, (row, col, size, growth) in enumerate(boxes, start=1):
            half = size * (1.0 + growth * k / 25.0)
            top, left = int(row - half), int(col - half)
            labels[
                max(top, 0) : max(int(row + half), 0), max(left, 0) : max(int(col + half), 0)
            ] = label * 7
        if rng.random() < 0.2:
            labels[rng.random(labels.shape) < 0.05] = 99
        frame = Frame(
            labels=labels,
            depth_m=np.ones(labels.shape, np.float32),
            t_s=k * DT_S,
            dt_s=DT_S,
            desired_bearing_rad=float(rng.uniform(-1.0, 1.0)),
            desired_accel=float(rng.uniform(-1.0, 1.0)),
        )
        full = run_pipeline(frame, params, full_state, full=True)
        band = run_pipeline(frame, params, band_state, full=False)
        full_state, band_state = full.state, band.state

        # The reference: per-pixel moments, then the same estimator and per-pixel fields.
        expected = reference_label_scales(labels)
        for name in SCALE_FIELDS:
            assert_identical(getattr(full.scales, name), expected[name], name)
        tau, rate, reference_state = estimate_tau(full.scales, reference_state, params, dt_s=DT_S)
        assert_identical(full.tau_s, tau, "tau")
        assert_identical(full.tau_rate, rate, "tau_rate")
        for out, is_full in ((full, True), (band, False)):
            assert_matches_reference(out, labels, tau, rate, params, frame, full=is_full)
            assert_identical(out.state.scale_history, reference_state.scale_history)
            assert_identical(out.state.tau_s, reference_state.tau_s)
        assert full.command == band.command


@pytest.mark.parametrize("seed", range(30))
def test_rate_free_soft_constraint_equals_soft_constraint(seed):
    rng = np.random.default_rng(seed)
    lo = -float(rng.choice([0.0, 1.0, 50.0, 1e300])) * rng.random()
    shape = ShapeParams(
        translation=float(rng.normal() * 10),
        range_min=lo,
        range_max=lo + float(rng.choice([0.0, 1.0, 100.0, 1e300])),
        alpha=float(10 ** rng.uniform(-3, 3)),
        beta=float(10 ** rng.uniform(-3, 3)),
    )
    values = rng.normal(size=64) * 10.0 ** rng.uniform(-3, 300, 64)
    values[rng.random(64) < 0.3] = rng.choice([np.nan, np.inf, -np.inf, 0.0, -0.0], 1)
    for dtype in (np.float64, np.float32):
        cast = values if dtype == np.float64 else np.clip(values, -3e38, 3e38).astype(dtype)
        assert_identical(_soft_potential(cast, shape), soft_constraint(cast, shape)[0])


@pytest.mark.parametrize("seed", range(30))
def test_reduce_and_erode_equal_their_per_column_definitions(seed):
    rng = np.random.default_rng(seed)
    rows, width = int(rng.integers(1, 5)), int(rng.integers(1, 80))
    # Few distinct values, so that ties between rows and between columns are common, and a
    # distinct rate everywhere, so that taking the wrong one of two tied pixels shows.
    band = rng.choice([-np.inf, -3.0, -1.0, 0.0, 2.5], (rows, width))
    band_rate = rng.normal(size=(rows, width))
    for how in ("min", "mean"):
        potential, rate = reduce_band(band, band_rate, how=how)
        expected = reference_reduce(band, band_rate, how)
        assert_identical(potential, expected[0], f"{how} potential")
        assert_identical(rate, expected[1], f"{how} rate")
    potential, rate = reduce_band(band, band_rate)
    window = 2 * int(rng.integers(0, width)) + 1
    for edge in ("open", "blocked"):
        eroded = erode_profile(potential, rate, width_px=window, edge=edge)
        expected = reference_erode(potential, rate, window, edge)
        assert_identical(eroded[0], expected[0], f"{edge} eroded")
        assert_identical(eroded[1], expected[1], f"{edge} eroded rate")


@pytest.mark.parametrize("seed", range(40))
def test_band_centroids_from_runs_equal_the_per_pixel_moments(seed):
    rng = np.random.default_rng(seed)
    height, width = int(rng.integers(1, 30)), int(rng.integers(1, 90))
    labels = random_labels(rng, height, width, int(rng.choice([3, 20, 300])))
    start = int(rng.integers(0, height))
    rows = slice(start, int(rng.integers(start + 1, height + 1)))
    size = int(labels.max()) + 1 + int(rng.integers(0, 5))
    camera = PinholeCamera.from_hfov(width, height, float(rng.uniform(20.0, 160.0)))
    if seed % 4 == 3:  # an off-centre principal point: the per-pixel path is taken
        camera = PinholeCamera(width, height, camera.fx_px, camera.cx_px + 0.3, camera.cy_px)
    fast = _band_centroids(_label_runs(labels).band(rows), labels=size, camera=camera)
    expected = band_centroids(labels[rows], labels=size, camera=camera)
    assert_identical(fast[0], expected[0], "u")
    assert_identical(fast[1], expected[1], "half_width")
