"""The fast pipeline equals the straightforward per-pixel computation, bit for bit.

`run_pipeline` works per label and per run: the label image is measured run by run, C_h is
applied once per label and the full-frame field is filled run by run and wrapped without
re-validation, the band is cut from the runs, camera constants are cached, the controller
weights the reduced profile instead of the band, uses a rate-free C_s and a cached erosion
index, and the collision-course centroids come from the band's runs. Two references:

- per pixel: every pixel's moments, then C_h on every pixel of the τ image, rounded into a
  float32 field by `ISPField`'s overflow rule and validated by its public constructor;
- the same pipeline with every fast path above switched to its plain equivalent (per-pixel
  scales, `np.take` gathers and the checked `ISPField`, per-column reduce and erosion loops,
  the public `soft_constraint`, weights applied to the whole band, nothing cached), so the
  comparison follows whatever the controller composes.

Inputs are random label images (noise, blocks, 2.5-D columns), random parameters drawn from
their declarations, and random per-label τ and τ̇ that include -inf, +inf, NaN, the ends of the
hard range, values a hair outside it (whose potentials and rates overflow float32) and huge or
tiny magnitudes. Every intermediate, profile, the command and the next state must be
identical. pytest runs with warnings as errors, so an `inf - inf` slipped into a fast path
fails here too.
"""

from __future__ import annotations

import contextlib
import dataclasses
from collections.abc import Iterator

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import isp_studio.isp.control as control_module
import isp_studio.isp.guards as guards_module
import isp_studio.isp.pipeline as pipeline_module
from isp_studio.isp.camera import PinholeCamera
from isp_studio.isp.control import (
    _soft_at_zero,
    control_set,
    erode_profile,
    reduce_band,
)
from isp_studio.isp.course import band_centroids, band_centroids_of_runs
from isp_studio.isp.field import ISPField
from isp_studio.isp.frame import Frame
from isp_studio.isp.params import Params, declarations, from_flat
from isp_studio.isp.pipeline import initial_state, run_pipeline
from isp_studio.isp.tau import LabelScales, label_runs, measure_label_scales
from isp_studio.isp.transforms import (
    ShapeParams,
    hard_constraint,
    soft_constraint,
    soft_potential,
)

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
    """Every declared parameter drawn inside its bounds (or left at its default), choices too."""
    flat = Params().flat()
    for leaf in declarations():
        spec = leaf.spec
        if rng.random() < 0.35 or leaf.path.startswith(("camera.width", "camera.height")):
            continue
        if spec.choices is not None:
            flat[leaf.path] = str(rng.choice(spec.choices))
        elif leaf.kind is bool:
            flat[leaf.path] = bool(rng.random() < 0.5)
        elif leaf.kind is int:
            flat[leaf.path] = int(rng.integers(int(spec.lo), int(spec.hi) + 1))
        else:
            value = float(rng.uniform(spec.lo, spec.hi))
            flat[leaf.path] = value if value > spec.lo else (spec.lo + spec.hi) / 2
    for path in flat:  # the one cross-field rule: range_min <= range_max
        if path.endswith(".range_min"):
            other = path.replace(".range_min", ".range_max")
            low, high = sorted((flat[path], flat[other]))
            flat[path], flat[other] = low, high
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

    def center(coords: np.ndarray, origin: int) -> np.ndarray:
        # Mean of the pixel centres c + 0.5, summed from the image's centre column (row).
        total = np.bincount(flat, weights=coords, minlength=n_labels)
        out = np.full(n_labels, np.nan)
        present = area > 0
        out[present] = total[present] / area[present] + (origin + 0.5)
        return out

    return {
        "area_px": area,
        "height_px": extent(rows),
        "width_px": extent(cols),
        "touches_left": touches(labels[:, 0]),
        "touches_right": touches(labels[:, -1]),
        "touches_top": touches(labels[0, :]),
        "touches_bottom": touches(labels[-1, :]),
        "center_col_px": center(cols, width // 2),
        "center_row_px": center(rows, height // 2),
    }


def reference_field(labels: np.ndarray, tau: np.ndarray, rate: np.ndarray, hard: ShapeParams):
    """C_h on every pixel of the τ image, rounded to a float32 field, validated by ISPField().

    The rounding is the field's overflow rule (module docstring of `isp.field`): a finite
    potential below float32's range becomes -inf (rate 0), a rate beyond it saturates.
    """
    # τ < 0 (receding) costs no potential: C_h of +inf, rate 0 (the pipeline's rule).
    receding = tau < 0.0
    contact_tau = np.where(receding, np.inf, tau)
    contact_rate = np.where(receding, 0.0, rate)
    potential64, rate64 = hard_constraint(contact_tau[labels], hard, contact_rate[labels])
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


def per_pixel_scales(labels, *, max_label=None) -> tuple[LabelScales, None]:
    """`measure_label_runs` replaced: per-pixel moments and no runs (the plain path)."""
    arrays = reference_label_scales(np.asarray(labels))
    for array in arrays.values():
        array.flags.writeable = False
    return LabelScales(**arrays), None


@contextlib.contextmanager
def straightforward() -> Iterator[None]:
    """Within this block every fast path of the pipeline is replaced by its plain equivalent."""

    def plain_soft_potential(value, shape):
        return soft_constraint(value, shape)[0]

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(pipeline_module, "measure_label_runs", per_pixel_scales)
        patch.setattr(
            pipeline_module, "_camera_and_weights", pipeline_module._camera_and_weights.__wrapped__
        )
        patch.setattr(pipeline_module, "_band_rows", pipeline_module._band_rows.__wrapped__)
        for module in (pipeline_module, guards_module):
            patch.setattr(module, "section_shape", lambda section: section.shape())
        patch.setattr(guards_module, "soft_potential", plain_soft_potential)
        patch.setattr(control_module, "soft_potential", plain_soft_potential)
        patch.setattr(
            control_module, "_soft_at_zero", lambda shape: plain_soft_potential(0.0, shape)
        )
        patch.setattr(control_module, "_bearings", lambda camera: camera.bearings())
        patch.setattr(control_module, "_weights_keep_order", lambda *args: False)
        patch.setattr(
            control_module, "reduce_band", lambda p, r, *, how="min": reference_reduce(p, r, how)
        )
        patch.setattr(
            control_module,
            "erode_profile",
            lambda p, r, *, width_px, edge="open": reference_erode(p, r, width_px, edge),
        )
        yield


def assert_same_outputs(fast, plain) -> None:
    """Every array, number and command of two PipelineOutputs is identical."""
    for name in ("tau_s", "tau_rate", "hard_potential", "hard_rate", "on_course"):
        assert_identical(getattr(fast, name), getattr(plain, name), name)
    assert fast.band == plain.band
    for spec in dataclasses.fields(fast.scales):
        assert_identical(
            getattr(fast.scales, spec.name), getattr(plain.scales, spec.name), f"scales.{spec.name}"
        )
    for spec in dataclasses.fields(fast.control_set):
        assert_identical(
            getattr(fast.control_set, spec.name),
            getattr(plain.control_set, spec.name),
            f"control_set.{spec.name}",
        )
    for spec in dataclasses.fields(fast.decision):
        if spec.name != "command":
            assert_identical(
                getattr(fast.decision, spec.name),
                getattr(plain.decision, spec.name),
                f"decision.{spec.name}",
            )
    assert fast.command == plain.command
    for spec in dataclasses.fields(fast.state):
        a, b = getattr(fast.state, spec.name), getattr(plain.state, spec.name)
        if spec.name == "odometry" and a is not None and b is not None:
            for part in dataclasses.fields(a):
                assert_identical(
                    getattr(a, part.name), getattr(b, part.name), f"state.odometry.{part.name}"
                )
        elif isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
            assert_identical(a, b, f"state.{spec.name}")
        else:
            assert a == b, f"state.{spec.name}"
    if fast.hard_field is not None and plain.hard_field is not None:
        assert_identical(fast.hard_field.potential, plain.hard_field.potential, "potential")
        assert_identical(fast.hard_field.rate, plain.hard_field.rate, "rate")


def assert_per_pixel_field(out, labels, tau, rate, params) -> None:
    """The full-frame field equals C_h applied to every pixel of the τ image."""
    field = reference_field(labels, tau, rate, params.hard.shape())
    assert_identical(out.hard_field.potential, field.potential, "hard_field.potential")
    assert_identical(out.hard_field.rate, field.rate, "hard_field.rate")
    assert not out.hard_field.potential.flags.writeable
    assert not out.hard_field.rate.flags.writeable


def make_frame(labels, rng, *, t_s=0.0) -> Frame:
    return Frame(
        labels=labels,
        depth_m=np.ones(labels.shape, np.float32),
        t_s=t_s,
        dt_s=DT_S,
        desired_bearing_rad=float(rng.uniform(-4.0, 4.0)),
        desired_accel=float(rng.uniform(-1.5, 1.5)),
        heading_rad=float(rng.uniform(-3.0, 3.0)),
    )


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
    runs = label_runs(labels)
    table = rng.normal(size=(2, 4)).astype(np.float32)
    assert_identical(runs.gather(table), np.take(table, labels.astype(np.intp), axis=1))
    assert_identical(runs.gather(table[0]), np.take(table[0], labels.astype(np.intp)))
    start = int(rng.integers(0, height))
    rows = slice(start, int(rng.integers(start + 1, height + 1)))
    assert_identical(runs.band(rows).gather(table[1]), np.take(table[1], labels[rows]))
    assert measure_label_scales(labels).num_labels == int(labels.max()) + 1


@pytest.mark.parametrize("seed", range(60))
def test_fields_and_control_equal_the_per_pixel_computation(seed, monkeypatch):
    rng = np.random.default_rng(seed)
    params = random_params(rng)
    height, width = int(rng.integers(1, 40)), int(rng.integers(1, 64))
    labels = random_labels(rng, height, width, int(rng.choice([3, 20, 300])))
    frame = make_frame(labels, rng)
    # The estimator's τ and τ̇ are replaced by random ones (its next state is kept): what
    # follows is the fast path from the per-label τ on, on the same values in every run.
    estimate = pipeline_module.estimate_tau
    injected: dict[str, np.ndarray] = {}

    def random_estimate(scales, state, params, *, dt_s, **odometry):
        _, _, next_state = estimate(scales, state, params, dt_s=dt_s, **odometry)
        size = next_state.tau_s.shape[0]
        if "tau" not in injected:
            injected["tau"] = random_tau(rng, size, params.hard.shape())
            injected["rate"] = random_rate(rng, size)
        return injected["tau"], injected["rate"], next_state

    monkeypatch.setattr(pipeline_module, "estimate_tau", random_estimate)
    full = run_pipeline(frame, params, initial_state(), full=True)
    band = run_pipeline(frame, params, initial_state(), full=False)
    with straightforward():
        plain = run_pipeline(frame, params, initial_state(), full=True)
    assert_per_pixel_field(full, labels, injected["tau"], injected["rate"], params)
    assert band.hard_field is None
    assert_same_outputs(full, plain)
    assert_same_outputs(band, plain)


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
    window = params.perception.window_frames
    full_state = band_state = plain_state = initial_state(window)
    for k in range(25):
        labels = np.zeros((height, width), dtype=np.uint16)
        for label, (row, col, size, growth) in enumerate(boxes, start=1):
            half = size * (1.0 + growth * k / 25.0)
            top, left = max(int(row - half), 0), max(int(col - half), 0)
            labels[top : max(int(row + half), 0), left : max(int(col + half), 0)] = label * 7
        if rng.random() < 0.2:
            labels[rng.random(labels.shape) < 0.05] = 99
        frame = make_frame(labels, rng, t_s=k * DT_S)
        full = run_pipeline(frame, params, full_state, full=True)
        band = run_pipeline(frame, params, band_state, full=False)
        with straightforward():
            plain = run_pipeline(frame, params, plain_state, full=True)
        full_state, band_state, plain_state = full.state, band.state, plain.state
        assert_per_pixel_field(full, labels, full.tau_s, full.tau_rate, params)
        assert_same_outputs(full, plain)
        assert_same_outputs(band, plain)


def test_the_straightforward_switch_reaches_the_plain_paths(monkeypatch):
    """Guard the reference itself: inside it, no run-based or cached fast path is taken."""

    def forbidden(*args, **kwargs):
        raise AssertionError("a fast path ran inside straightforward()")

    monkeypatch.setattr(pipeline_module, "trusted_field", forbidden)
    monkeypatch.setattr(guards_module, "band_centroids_of_runs", forbidden)
    rng = np.random.default_rng(7)
    labels = random_labels(rng, 20, 30, 20)
    with straightforward():
        run_pipeline(make_frame(labels, rng), Params(), initial_state(), full=True)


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
        assert_identical(soft_potential(cast, shape), soft_constraint(cast, shape)[0])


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
    fast = band_centroids_of_runs(label_runs(labels).band(rows), labels=size, camera=camera)
    expected = band_centroids(labels[rows], labels=size, camera=camera)
    assert_identical(fast[0], expected[0], "u")
    assert_identical(fast[1], expected[1], "half_width")


@pytest.mark.parametrize("seed", range(20))
def test_zero_gain_control_set_bias_is_one_constant(seed):
    """C_s(0·a) = C_s(±0) is one value for every finite a: the shortcut sd_control takes."""
    rng = np.random.default_rng(seed)
    shape = ShapeParams(
        translation=float(rng.normal() * 5),
        range_min=-float(rng.uniform(0, 60)),
        range_max=float(rng.uniform(0, 60)),
        alpha=float(10 ** rng.uniform(-3, 2)),
        beta=float(10 ** rng.uniform(-2, 2)),
    )
    a_max = rng.uniform(-1.0, 1.0, 50)
    a_max[:5] = [0.0, -0.0, 1.0, -1.0, 1e-300]
    expected = soft_constraint(0.0 * a_max, shape)[0]
    assert_identical(np.full(a_max.shape, _soft_at_zero(shape)), expected)


@pytest.mark.parametrize("seed", range(30))
def test_weighting_the_reduced_profile_equals_weighting_the_band(seed):
    """control_set on a float32 band (reduce, then weight) equals it on the same band in float64
    (weight, then reduce), including ties, -inf, signed zeros and extreme weights."""
    rng = np.random.default_rng(seed)
    rows, width = int(rng.integers(1, 8)), int(rng.integers(1, 80))
    pool = np.array(
        [-np.inf, -1e38, -3.0, -1.0000001, -1.0, -0.0, 0.0, 1e-40, 2.5], dtype=np.float32
    )
    band = rng.choice(pool, (rows, width)).astype(np.float32)
    band_rate = rng.normal(size=(rows, width)).astype(np.float32)
    band_rate[np.isneginf(band)] = 0.0
    weights = rng.choice([1.0, 0.5, 1e-200, 1e200, 2.0**-873, 0.9999999999], width)
    kwargs = dict(
        k_p=float(rng.uniform(0, 2)),
        k_d=float(rng.uniform(-1, 1)),
        accel_shape=ShapeParams(range_min=-1.0, range_max=1.0),
        erosion_width_px=2 * int(rng.integers(0, 5)) + 1,
        column_weights=weights,
    )
    fast = control_set(band, band_rate, **kwargs)
    plain = control_set(band.astype(np.float64), band_rate.astype(np.float64), **kwargs)
    for spec in dataclasses.fields(fast):
        assert_identical(getattr(fast, spec.name), getattr(plain, spec.name), spec.name)


# -- each fast path against its plain version, as properties -----------------------------------

#: Values that stress the transforms: the special floats and magnitudes near the float32 and
#: float64 limits, besides ordinary ones.
SPECIAL_VALUES = [np.nan, np.inf, -np.inf, 0.0, -0.0, 1e-300, -1e-300, 3.4e38, -3.4e38, 1e308]


@st.composite
def shape_params(draw) -> ShapeParams:
    lo = draw(st.sampled_from([0.0, -1.0, -50.0, -1e300]) | st.floats(-1e3, 1e3))
    width = draw(st.sampled_from([0.0, 1.0, 100.0, 1e300]) | st.floats(0.0, 1e3))
    return ShapeParams(
        translation=draw(st.floats(-100.0, 100.0)),
        range_min=lo,
        range_max=lo + width,
        alpha=draw(st.floats(1e-3, 1e3)),
        beta=draw(st.floats(1e-3, 1e3)),
    )


@settings(max_examples=300, deadline=None)
@given(
    shape=shape_params(),
    values=st.lists(
        st.sampled_from(SPECIAL_VALUES) | st.floats(allow_nan=True, allow_infinity=True),
        min_size=0,
        max_size=40,
    ),
    float32=st.booleans(),
)
def test_soft_potential_is_soft_constraints_potential_bit_for_bit(shape, values, float32):
    """transforms.soft_potential (the controller's rate-free C_s) against soft_constraint."""
    array = np.asarray(values, dtype=np.float64)
    if float32:
        with np.errstate(over="ignore"):
            array = array.astype(np.float32)
    assert_identical(soft_potential(array, shape), soft_constraint(array, shape)[0])


@settings(max_examples=200, deadline=None)
@given(
    height=st.integers(1, 12),
    width=st.integers(1, 40),
    seed=st.integers(0, 2**32 - 1),
    n_labels=st.sampled_from([2, 5, 40]),
    hfov_deg=st.floats(10.0, 170.0),
    cx_shift=st.sampled_from([0.0, 0.0, 0.5, 0.3]),
    extra_labels=st.integers(0, 4),
)
def test_band_centroids_of_runs_equal_band_centroids(
    height, width, seed, n_labels, hfov_deg, cx_shift, extra_labels
):
    """course.band_centroids_of_runs (from the band's runs) against band_centroids (per
    pixel), for centred cameras (the closed forms) and off-centre ones (the fallback)."""
    rng = np.random.default_rng(seed)
    labels = random_labels(rng, height, width, n_labels)
    start = int(rng.integers(0, height))
    rows = slice(start, int(rng.integers(start + 1, height + 1)))
    size = int(labels.max()) + 1 + extra_labels
    centred = PinholeCamera.from_hfov(width, height, hfov_deg)
    camera = PinholeCamera(width, height, centred.fx_px, centred.cx_px + cx_shift, centred.cy_px)
    fast = band_centroids_of_runs(label_runs(labels).band(rows), labels=size, camera=camera)
    expected = band_centroids(labels[rows], labels=size, camera=camera)
    assert_identical(fast[0], expected[0], "u")
    assert_identical(fast[1], expected[1], "half_width")


@settings(max_examples=200, deadline=None)
@given(
    height=st.integers(1, 16),
    width=st.integers(1, 40),
    seed=st.integers(0, 2**32 - 1),
    dtype=st.sampled_from([np.uint8, np.int8, np.uint16, np.int16, np.int32]),
)
def test_the_opencv_and_numpy_run_encoders_give_the_same_runs(height, width, seed, dtype):
    """tau.label_runs encodes with OpenCV's compare and findNonZero for the dtypes OpenCV
    takes and with numpy's not_equal and flatnonzero for the others: the same runs."""
    rng = np.random.default_rng(seed)
    image = random_labels(rng, height, width, int(rng.choice([2, 5, 100]))).astype(dtype)
    by_opencv = label_runs(image)
    by_numpy = label_runs(image.astype(np.int64))  # int64: not an OpenCV depth
    assert by_opencv.shape == by_numpy.shape == (height, width)
    for name in ("rows", "cols", "lengths"):
        assert_identical(getattr(by_opencv, name), getattr(by_numpy, name), name)
    assert np.array_equal(by_opencv.labels.astype(np.int64), by_numpy.labels)
