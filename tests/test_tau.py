"""τ from scale, τ̇, the braking decision and per-label scale measurement (isp_studio.isp.tau)."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from isp_studio.isp.tau import (
    BRAKING_TAU_RATE_THRESHOLD,
    LabelScales,
    braking_adequate,
    measure_label_scales,
    tau_from_scale,
    tau_from_scale_history,
    tau_rate,
    with_span_heights,
)


def pinhole_scale(depth_m, *, focal_px=320.0, size_m=1.5):
    """Image scale s = f*S/Z of a face of extent S at depth Z."""
    return focal_px * size_m / np.asarray(depth_m, dtype=np.float64)


# tau_from_scale --------------------------------------------------------------------------------


@pytest.mark.parametrize("focal_px, size_m", [(1.0, 1.0), (320.0, 1.5), (1234.5, 0.07)])
def test_tau_from_scale_is_exact_for_a_constant_speed_approach(focal_px, size_m):
    prev_depth_m, closing_mps, dt_s = 17.0, 1.2, 10.37
    depth_m = prev_depth_m - closing_mps * dt_s  # 4.556 m
    tau_s = tau_from_scale(
        pinhole_scale(depth_m, focal_px=focal_px, size_m=size_m),
        pinhole_scale(prev_depth_m, focal_px=focal_px, size_m=size_m),
        dt_s,
    )
    assert tau_s == pytest.approx(3.79667, abs=1e-4)
    assert tau_s == pytest.approx(depth_m / closing_mps, rel=1e-12)


def test_tau_from_scale_unchanged_scale_is_plus_inf():
    assert tau_from_scale(12.0, 12.0, 0.1) == math.inf


def test_tau_from_scale_receding_is_negative():
    # Receding at 2 m/s from 10 m to 10.2 m: τ = -Z_k/u = -5.1 s.
    tau_s = tau_from_scale(pinhole_scale(10.2), pinhole_scale(10.0), 0.1)
    assert tau_s < 0.0
    assert tau_s == pytest.approx(-5.1, rel=1e-12)


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf])
def test_tau_from_scale_rejects_invalid_scales(bad):
    with pytest.raises(ValueError, match="scale"):
        tau_from_scale(bad, 10.0, 0.1)
    with pytest.raises(ValueError, match="prev_scale"):
        tau_from_scale(10.0, bad, 0.1)
    with pytest.raises(ValueError, match="scale"):
        tau_from_scale(np.array([10.0, bad]), np.array([9.0, 9.0]), 0.1)


@pytest.mark.parametrize("bad_dt", [0.0, -0.1, math.nan, math.inf])
def test_tau_from_scale_rejects_invalid_dt(bad_dt):
    with pytest.raises(ValueError, match="dt_s"):
        tau_from_scale(11.0, 10.0, bad_dt)


def test_tau_from_scale_is_vectorised_and_broadcasts():
    depth_prev_m = np.array([[10.0, 20.0, 30.0], [5.0, 8.0, 9.0]])
    closing_mps = np.array([[1.0, -2.0, 0.0], [3.0, 0.5, 4.0]])
    dt_s = 0.25
    depth_m = depth_prev_m - closing_mps * dt_s
    tau_s = tau_from_scale(pinhole_scale(depth_m), pinhole_scale(depth_prev_m), dt_s)
    assert tau_s.shape == (2, 3)
    assert tau_s.dtype == np.float64
    moving = closing_mps != 0.0
    np.testing.assert_allclose(tau_s[moving], depth_m[moving] / closing_mps[moving], rtol=1e-12)
    assert np.isposinf(tau_s[~moving]).all()
    # A scalar previous scale broadcasts against an array of current scales.
    assert tau_from_scale(np.array([2.0, 1.0, 4.0]), 2.0, 1.0).tolist() == [math.inf, -2.0, 1.0]


@given(
    prev_depth_m=st.floats(0.5, 200.0),
    closing_mps=st.floats(0.05, 40.0),
    dt_s=st.floats(1e-3, 1.0),
)
def test_tau_from_scale_matches_depth_over_speed(prev_depth_m, closing_mps, dt_s):
    depth_m = prev_depth_m - closing_mps * dt_s
    # Keep the object in front of the camera and the depth change resolvable in float64.
    if depth_m < 0.05 or closing_mps * dt_s < 1e-6 * prev_depth_m:
        return
    tau_s = tau_from_scale(pinhole_scale(depth_m), pinhole_scale(prev_depth_m), dt_s)
    # The inputs carry one rounding each (s = f*S/Z); the division amplifies it by
    # Z_{k-1}/(Z_{k-1} - Z_k), so the tolerance scales with that condition number.
    condition = prev_depth_m / (closing_mps * dt_s)
    assert tau_s == pytest.approx(depth_m / closing_mps, rel=1e-9 + 1e-15 * condition)


# tau_from_scale_history ------------------------------------------------------------------------


def approach_scales(n_frames, dt_s, *, depth_now_m, closing_mps, focal_px=320.0, size_m=1.5):
    """(K,) scales of a constant-speed approach, oldest first, ending at `depth_now_m`."""
    t_s = (np.arange(n_frames) - (n_frames - 1)) * dt_s
    depth_m = np.asarray(depth_now_m) - np.asarray(closing_mps) * t_s[:, np.newaxis]
    return pinhole_scale(depth_m, focal_px=focal_px, size_m=size_m)


def test_history_is_exact_on_noise_free_constant_speed_data():
    depth_now_m = np.array([4.0, 12.5, 30.0, 7.0])
    closing_mps = np.array([1.0, 3.3, 9.0, -0.7])  # the last one recedes
    scales = approach_scales(10, 0.05, depth_now_m=depth_now_m, closing_mps=closing_mps)
    tau_s = tau_from_scale_history(scales, 0.05)
    assert tau_s.shape == (4,)
    np.testing.assert_allclose(tau_s, depth_now_m / closing_mps, rtol=1e-9)


def test_history_with_two_frames_equals_two_frame_estimator():
    rng = np.random.default_rng(7)
    prev_scale = rng.uniform(2.0, 80.0, size=50)
    scale = prev_scale * rng.uniform(0.8, 1.25, size=50)
    scale[:5] = prev_scale[:5]  # unchanged: +inf from both
    history = tau_from_scale_history(np.stack([prev_scale, scale]), 0.04)
    two_frame = tau_from_scale(scale, prev_scale, 0.04)
    assert np.isposinf(history[:5]).all()
    np.testing.assert_allclose(history, two_frame, rtol=1e-12)


def test_history_unchanged_scale_is_plus_inf_and_receding_is_negative():
    scales = np.array([[7.0, 10.0], [7.0, 9.0], [7.0, 8.0]])
    tau_s = tau_from_scale_history(scales, 0.1)
    assert tau_s[0] == math.inf
    assert tau_s[1] < 0.0


def test_history_handles_gaps():
    dt_s = 0.1
    scales = approach_scales(8, dt_s, depth_now_m=np.array([6.0]), closing_mps=np.array([2.0]))
    scales[[1, 2, 5], 0] = np.nan
    assert tau_from_scale_history(scales, dt_s)[0] == pytest.approx(3.0, rel=1e-9)
    # Two valid samples that are not adjacent still define the line.
    sparse = np.full_like(scales, np.nan)
    sparse[[0, -1]] = scales[[0, -1]]
    assert tau_from_scale_history(sparse, dt_s)[0] == pytest.approx(3.0, rel=1e-9)


def test_history_needs_the_current_sample_and_two_samples():
    scales = np.array(
        [
            [10.0, 10.0, np.nan, 10.0],
            [11.0, np.nan, np.nan, 11.0],
            [12.0, 12.0, 12.0, np.nan],  # current frame
        ]
    )
    tau_s = tau_from_scale_history(scales, 0.1)
    assert np.isfinite(tau_s[:2]).all()
    assert np.isnan(tau_s[2])  # one sample only
    assert np.isnan(tau_s[3])  # current sample missing
    assert np.isnan(tau_from_scale_history(scales[-1:], 0.1)).all()  # K = 1
    assert tau_from_scale_history(np.empty((5, 0)), 0.1).shape == (0,)


def test_history_is_fail_safe_on_inconsistent_data():
    # The scale jumps a hundredfold in the last three frames (e.g. two labels merged): the
    # fitted line reaches q <= 0 now while approaching, which must read as contact (τ = 0),
    # not as a receding object (negative τ).
    scales = np.array([[0.01], [1.0], [1.0], [1.0]])
    assert tau_from_scale_history(scales, 0.1)[0] == 0.0


@pytest.mark.parametrize("bad", [0.0, -2.0, math.inf, -math.inf])
def test_history_rejects_invalid_scales(bad):
    scales = np.full((3, 2), 5.0)
    scales[1, 1] = bad
    with pytest.raises(ValueError, match="scales"):
        tau_from_scale_history(scales, 0.1)


def test_history_rejects_bad_shapes_and_dt():
    with pytest.raises(ValueError, match="scales"):
        tau_from_scale_history(np.ones(4), 0.1)
    with pytest.raises(ValueError, match="dt_s"):
        tau_from_scale_history(np.ones((3, 2)), 0.0)
    with pytest.raises(ValueError, match="dt_s"):
        tau_from_scale_history(np.ones((3, 2)), -1.0)


def test_history_beats_two_frame_on_pixel_rounded_scales():
    """Least squares over a 12-frame window is far more accurate on whole-pixel scales.

    Setup: the default camera (fx = 320 px), 30 frames/s, faces 0.5-2 m tall approaching at
    2-10 m/s with true τ in 1-5 s; scales are rounded to whole pixels, as a label image does.
    Measured (seeds 0-5, 500 approaches each): LS median relative error 0.045-0.057; two-frame
    median +inf (about 60% of the frames see an unchanged rounded scale, hence τ = +inf), and
    0.34-0.46 over its finite estimates alone.

    The bound 0.08: rounding error is about uniform with σ_s = 1/sqrt(12) px; on q = 1/s it is
    σ_s/s², and the LS slope over K = 12 frames has σ_b = σ_q/sqrt(K(K²-1)/12) = σ_q/sqrt(143),
    while b = q*Δt/τ. So σ_τ/τ ≈ σ_s*τ/(s*Δt*sqrt(143)) ≈ 0.10 for a typical s = 22 px, τ = 3 s,
    whose median |error| is 0.674*0.10 ≈ 0.067; 0.08 leaves room for that estimate's slack.
    """
    rng = np.random.default_rng(0)
    n, n_frames, dt_s, focal_px = 500, 12, 1.0 / 30.0, 320.0
    size_m = rng.uniform(0.5, 2.0, n)
    closing_mps = rng.uniform(2.0, 10.0, n)
    true_tau_s = rng.uniform(1.0, 5.0, n)
    scales = np.round(
        approach_scales(
            n_frames,
            dt_s,
            depth_now_m=true_tau_s * closing_mps,
            closing_mps=closing_mps,
            focal_px=focal_px,
            size_m=size_m,
        )
    )
    least_squares = tau_from_scale_history(scales, dt_s)
    two_frame = tau_from_scale(scales[-1], scales[-2], dt_s)
    ls_error = np.median(np.abs(least_squares - true_tau_s) / true_tau_s)
    two_frame_error = np.median(np.abs(two_frame - true_tau_s) / true_tau_s)
    finite = np.isfinite(two_frame)
    two_frame_finite_error = np.median(
        np.abs(two_frame[finite] - true_tau_s[finite]) / true_tau_s[finite]
    )
    assert ls_error < 0.08
    assert ls_error < two_frame_error
    assert ls_error < two_frame_finite_error / 4.0


# tau_rate and braking_adequate -----------------------------------------------------------------


def test_tau_rate_on_hand_values():
    assert tau_rate(2.9, 3.0, 0.1) == pytest.approx(-1.0)  # constant speed: τ̇ = -1
    assert tau_rate(3.0, 3.0, 0.1) == 0.0
    rate = tau_rate(
        np.array([1.0, math.inf, 2.0, math.nan, -math.inf]),
        np.array([2.0, 3.0, math.inf, 1.0, 1.0]),
        0.5,
    )
    assert rate.tolist() == [-2.0, 0.0, 0.0, 0.0, 0.0]


def test_tau_rate_is_minus_one_along_a_constant_speed_approach():
    dt_s = 0.1
    scales = approach_scales(6, dt_s, depth_now_m=np.array([5.0]), closing_mps=np.array([2.0]))
    tau_s = tau_from_scale(scales[1:, 0], scales[:-1, 0], dt_s)
    np.testing.assert_allclose(tau_rate(tau_s[1:], tau_s[:-1], dt_s), -1.0, rtol=1e-9)


def test_tau_rate_rejects_invalid_dt():
    with pytest.raises(ValueError, match="dt_s"):
        tau_rate(1.0, 2.0, 0.0)


def test_braking_adequate_on_hand_values():
    assert BRAKING_TAU_RATE_THRESHOLD == -0.5
    assert braking_adequate(-0.5)  # the closed branch of eq. (9)
    assert not braking_adequate(np.nextafter(-0.5, -1.0))
    assert braking_adequate(0.0)
    assert not braking_adequate(-1.0)
    result = braking_adequate(np.array([-0.4, -0.5, -0.6, math.nan, math.inf, -math.inf]))
    assert result.dtype == bool
    assert result.tolist() == [True, True, False, False, True, False]  # NaN: fail safe


# measure_label_scales --------------------------------------------------------------------------


def test_rectangle():
    labels = np.zeros((6, 8), dtype=np.uint16)
    labels[1:4, 2:6] = 1
    scales = measure_label_scales(labels)
    assert isinstance(scales, LabelScales)
    assert scales.num_labels == 2
    assert scales.area_px[1] == 12
    assert scales.height_px[1] == pytest.approx(3.0, abs=1e-12)
    assert scales.width_px[1] == pytest.approx(4.0, abs=1e-12)
    assert scales.scale_px[1] == scales.height_px[1]
    assert not scales.touches_left[1] and not scales.touches_right[1]
    assert not scales.touches_top[1] and not scales.touches_bottom[1]


def test_label_zero_is_ignored_and_absent_labels_are_nan():
    labels = np.zeros((4, 5), dtype=np.uint16)
    labels[1, 1] = 3
    scales = measure_label_scales(labels)
    assert scales.num_labels == 4
    assert scales.area_px.tolist() == [0, 0, 0, 1]
    assert np.isnan(scales.height_px[:3]).all() and np.isnan(scales.width_px[:3]).all()
    assert scales.height_px[3] == 1.0 and scales.width_px[3] == 1.0
    # Label 0 touches every edge here but reports none: it is "nothing", not an object.
    for flags in (scales.touches_left, scales.touches_right, scales.touches_top):
        assert not flags.any()
    assert not scales.touches_bottom.any()


def test_two_labels():
    labels = np.zeros((10, 10), dtype=np.uint16)
    labels[0:2, 0:5] = 1  # 2 x 5, top-left corner
    labels[4:9, 7:10] = 2  # 5 x 3, right edge
    scales = measure_label_scales(labels)
    np.testing.assert_allclose(scales.height_px[1:], [2.0, 5.0], atol=1e-12)
    np.testing.assert_allclose(scales.width_px[1:], [5.0, 3.0], atol=1e-12)
    assert scales.area_px[1:].tolist() == [10, 15]
    assert scales.touches_left.tolist() == [False, True, False]
    assert scales.touches_top.tolist() == [False, True, False]
    assert scales.touches_right.tolist() == [False, False, True]
    assert scales.touches_bottom.tolist() == [False, False, False]


def test_l_shape():
    """An L of 5 pixels: column 0 rows 0-2 and row 2 columns 0-2.

        X . .
        X . .
        X X X

    Rows of the pixels: 0, 1, 2, 2, 2 -> mean 1.4, E[r²] = 13/5, var = 2.6 - 1.96 = 0.64, so
    height = sqrt(12*0.64 + 1) = sqrt(8.68) = sqrt(217)/5 ≈ 2.946: less than the 3-row bounding
    extent because most of the mass sits in the bottom row. Columns: 0, 0, 0, 1, 2, the same.
    """
    labels = np.zeros((5, 5), dtype=np.uint16)
    labels[1:4, 1] = 9
    labels[3, 1:4] = 9
    scales = measure_label_scales(labels)
    assert scales.area_px[9] == 5
    assert scales.height_px[9] == pytest.approx(math.sqrt(217.0) / 5.0, rel=1e-12)
    assert scales.width_px[9] == pytest.approx(math.sqrt(217.0) / 5.0, rel=1e-12)


def test_horizontally_sheared_shape_has_exact_height_but_not_width():
    # Four rows of 5 pixels, each shifted one column right of the one above: every covered row
    # holds the same count, so the row distribution is that of a 4-row rectangle.
    labels = np.zeros((12, 12), dtype=np.uint16)
    for row in range(2, 6):
        labels[row, row : row + 5] = 5
    scales = measure_label_scales(labels)
    assert scales.height_px[5] == pytest.approx(4.0, abs=1e-12)
    # Columns 2..9 are covered 1, 2, 3, 4, 4, 3, 2, 1 times, not uniformly: the moment
    # width (sqrt(12*var + 1) = sqrt(12*3.25 + 1) = sqrt(40)) is less than the 8-column box.
    assert scales.width_px[5] == pytest.approx(math.sqrt(40.0), rel=1e-12)


def test_vertically_sheared_shape_adds_the_spread_of_column_centres():
    # Each of 7 columns spans 4 rows, one row lower per column: var = (4² - 1)/12 within a
    # column plus var(0..6) = 4 between column centres, so height = sqrt(15 + 48 + 1) = 8,
    # not 4 (and not the 10-row bounding box either).
    labels = np.zeros((12, 12), dtype=np.uint16)
    for col in range(2, 9):
        labels[col - 1 : col + 3, col] = 5
    assert measure_label_scales(labels).height_px[5] == pytest.approx(8.0, abs=1e-12)


def test_edge_flags():
    labels = np.zeros((5, 6), dtype=np.uint16)
    labels[:, 0] = 1  # full left column: touches left, top and bottom
    labels[2, 5] = 2  # right edge only
    labels[0, 3] = 3  # top edge only
    labels[4, 2:4] = 4  # bottom edge only
    labels[2, 2] = 5  # interior
    scales = measure_label_scales(labels)
    assert scales.touches_left.tolist() == [False, True, False, False, False, False]
    assert scales.touches_right.tolist() == [False, False, True, False, False, False]
    assert scales.touches_top.tolist() == [False, True, False, True, False, False]
    assert scales.touches_bottom.tolist() == [False, True, False, False, True, False]


def test_empty_images():
    empty = measure_label_scales(np.zeros((4, 4), dtype=np.uint16))
    assert empty.num_labels == 1
    assert empty.area_px.tolist() == [0]
    assert np.isnan(empty.height_px).all()
    no_pixels = measure_label_scales(np.zeros((0, 7), dtype=np.uint16), max_label=3)
    assert no_pixels.num_labels == 4
    assert (no_pixels.area_px == 0).all() and np.isnan(no_pixels.width_px).all()
    assert not no_pixels.touches_left.any()


def test_pinhole_scaled_rectangle_gives_the_exact_scale_ratio():
    # A face 1.2 m tall and 0.6 m wide seen with fx = 120 px from 12, 9, 8 and 6 m renders at
    # the integer sizes 12 x 6, 16 x 8, 18 x 9 and 24 x 12 px.
    focal_px, height_m, width_m = 120.0, 1.2, 0.6
    depths_m = np.array([12.0, 9.0, 8.0, 6.0])
    measured = []
    for depth_m in depths_m:
        rows, cols = round(focal_px * height_m / depth_m), round(focal_px * width_m / depth_m)
        assert rows == pytest.approx(focal_px * height_m / depth_m)
        labels = np.zeros((40, 50), dtype=np.uint16)
        labels[20 - rows // 2 : 20 - rows // 2 + rows, 30 : 30 + cols] = 4
        measured.append(measure_label_scales(labels).scale_px[4])
    measured = np.array(measured)
    np.testing.assert_allclose(measured / measured[0], depths_m[0] / depths_m, rtol=1e-12)
    # And therefore τ from the measured scales is exact: closing at 1.5 m/s from 9 m to 8 m.
    dt_s = 1.0 / 1.5
    assert tau_from_scale(measured[2], measured[1], dt_s) == pytest.approx(8.0 / 1.5, rel=1e-12)


def test_large_max_label_on_a_small_image():
    labels = np.zeros((6, 7), dtype=np.uint16)
    labels[0:3, 0:2] = 60000
    labels[4:6, 3:7] = 17
    scales = measure_label_scales(labels, max_label=60000)
    assert scales.num_labels == 60001
    assert scales.area_px.sum() == 14
    assert scales.area_px[60000] == 6 and scales.area_px[17] == 8
    assert scales.height_px[60000] == pytest.approx(3.0) and scales.width_px[60000] == 2.0
    assert scales.height_px[17] == pytest.approx(2.0) and scales.width_px[17] == 4.0
    assert np.isnan(scales.height_px).sum() == 60001 - 2
    assert scales.touches_left[60000] and scales.touches_bottom[17] and scales.touches_right[17]


def test_max_label_keeps_the_shape_and_is_checked():
    labels = np.zeros((3, 3), dtype=np.uint16)
    labels[1, 1] = 2
    assert measure_label_scales(labels, max_label=9).num_labels == 10
    with pytest.raises(ValueError, match="max_label"):
        measure_label_scales(labels, max_label=1)
    with pytest.raises(ValueError, match="max_label"):
        measure_label_scales(labels, max_label=-1)


def test_other_integer_dtypes_are_accepted():
    labels = np.zeros((3, 4), dtype=np.uint64)
    labels[0:2, 1:3] = 2
    for dtype in (np.uint8, np.int32, np.uint64):
        scales = measure_label_scales(labels.astype(dtype))
        assert scales.area_px[2] == 4
        assert scales.height_px[2] == pytest.approx(2.0)


def test_invalid_label_images_are_rejected():
    with pytest.raises(ValueError, match="2-D"):
        measure_label_scales(np.zeros(5, dtype=np.uint16))
    with pytest.raises(ValueError, match="integer"):
        measure_label_scales(np.zeros((2, 2), dtype=np.float32))
    with pytest.raises(ValueError, match=">= 0"):
        measure_label_scales(np.array([[0, -1]], dtype=np.int32))


def test_results_are_read_only():
    labels = np.zeros((3, 3), dtype=np.uint16)
    labels[1, 1] = 1
    scales = measure_label_scales(labels)
    with pytest.raises(ValueError):
        scales.height_px[1] = 2.0


@given(
    top=st.integers(0, 20),
    left=st.integers(0, 20),
    rows=st.integers(1, 20),
    cols=st.integers(1, 20),
)
def test_any_rectangle_measures_exactly(top, left, rows, cols):
    labels = np.zeros((40, 41), dtype=np.uint16)
    labels[top : top + rows, left : left + cols] = 1
    scales = measure_label_scales(labels)
    assert scales.area_px[1] == rows * cols
    assert scales.height_px[1] == pytest.approx(rows, abs=1e-9)
    assert scales.width_px[1] == pytest.approx(cols, abs=1e-9)
    assert scales.touches_top[1] == (top == 0)
    assert scales.touches_left[1] == (left == 0)


# The least-squares fit equals its masked-sum formulation bit for bit --------------------------


def masked_sum_tau(s: np.ndarray, dt_s: float, degree) -> np.ndarray:
    """`tau_from_scale_history` as first written: every sum a masked sum over the window, the
    parabola's normal equations assembled entry by entry. The optimised fit must give the same
    bits: the "auto" F statistic lands exactly on its threshold for pixel-quantised histories,
    so any other rounding changes which model is used."""
    from isp_studio.isp.tau import CURVATURE_F_CRITICAL, RECENT_FRAMES

    n_frames, n_labels = s.shape
    tau = np.full(n_labels, np.nan)
    valid = ~np.isnan(s)
    n_valid = valid.sum(axis=0)
    fit = valid[-1] & (n_valid >= 2)
    if n_frames < 2 or not fit.any():
        return tau
    valid = valid[:, fit]
    n = n_valid[fit].astype(np.float64)
    q = 1.0 / np.where(valid, s[:, fit], 1.0)
    q_now = q[-1]
    t = (np.arange(n_frames, dtype=np.float64) - (n_frames - 1))[:, np.newaxis]
    t_mean = np.where(valid, t, 0.0).sum(axis=0) / n
    t_dev = np.where(valid, t - t_mean, 0.0)
    dq = np.where(valid, q - q_now, 0.0)
    slope = (t_dev * dq).sum(axis=0) / (t_dev * t_dev).sum(axis=0)
    intercept = q_now + (dq.sum(axis=0) / n - slope * t_mean)
    changed = np.zeros(n.shape, dtype=bool)
    quadratic = n >= (3 if degree == 2 else 4)
    if degree in (2, "auto") and quadratic.any():
        dq_q, valid_q = dq[:, quadratic], valid[:, quadratic]
        w = valid_q.astype(np.float64)
        powers = [np.where(valid_q, t**k, 0.0).sum(axis=0) for k in range(5)]
        normal = np.empty((dq_q.shape[1], 3, 3))
        for i in range(3):
            for j in range(3):
                normal[:, i, j] = powers[i + j]
        rhs = np.stack([(w * t**k * dq_q).sum(axis=0) for k in range(3)], axis=1)
        a2, b2, c2 = np.linalg.solve(normal, rhs[..., np.newaxis])[..., 0].T
        use = np.ones(a2.shape, dtype=bool)
        if degree == "auto":
            a1 = intercept[quadratic] - q_now[quadratic]
            rss1 = (np.where(valid_q, dq_q - a1 - slope[quadratic] * t, 0.0) ** 2).sum(0)
            fit2 = a2 + b2 * t + c2 * t * t
            rss2 = (np.where(valid_q, dq_q - fit2, 0.0) ** 2).sum(0)
            with np.errstate(divide="ignore", invalid="ignore"):
                f_stat = np.where(rss2 > 0, (rss1 - rss2) * (n[quadratic] - 3.0) / rss2, np.inf)
            use = np.where(rss1 > 0, f_stat > CURVATURE_F_CRITICAL, False)
        chosen = np.flatnonzero(quadratic)[use]
        slope[chosen] = b2[use]
        intercept[chosen] = q_now[chosen] + a2[use]
        if degree == "auto":
            r = np.where(valid_q, dq_q - np.where(use, fit2, a1 + slope[quadratic] * t), 0.0)
            m = valid_q.sum(axis=0)
            recent = valid_q & (t > -RECENT_FRAMES)
            m_recent = recent.sum(axis=0)
            dof = m - np.where(use, 3.0, 2.0)
            ok = (m_recent >= 3) & (dof > 0) & (m > m_recent)
            sigma = np.sqrt((r * r).sum(axis=0) / np.where(ok, dof, 1.0))
            mean_recent = np.where(recent, r, 0.0).sum(axis=0) / np.maximum(m_recent, 1)
            with np.errstate(divide="ignore", invalid="ignore"):
                z = np.abs(mean_recent) * np.sqrt(m_recent) / sigma
            changed[quadratic] = ok & (sigma > 0) & (z > 1.5)
    tau_fit = np.full(slope.shape, np.inf)
    with np.errstate(over="ignore"):
        np.divide(-intercept * dt_s, slope, out=tau_fit, where=slope != 0.0)
    tau_fit[(slope < 0.0) & (intercept <= 0.0)] = 0.0
    if degree == "auto" and n_frames > RECENT_FRAMES and changed.any():
        tau_fit[changed] = masked_sum_tau(s[-RECENT_FRAMES:, fit][:, changed], dt_s, 1)
    tau[fit] = tau_fit
    return tau


@st.composite
def scale_histories(draw):
    """(K, L) windows: approaches, pixel-quantised steps (two levels), constant scales, huge or
    tiny magnitudes, gaps, labels with only 2 or 3 samples."""
    n_frames = draw(st.integers(2, 120))
    columns = []
    for _ in range(draw(st.integers(1, 6))):
        kind = draw(st.sampled_from(["approach", "steps", "constant", "noise"]))
        start = draw(st.sampled_from([1e-300, 1e-5, 3.0, 15.0, 1e5, 1e300]))
        t = np.arange(n_frames, dtype=np.float64)
        if kind == "approach":
            rate = draw(st.floats(-0.02, 0.05)) / n_frames
            accel = draw(st.floats(-0.5, 0.5)) / n_frames**2
            column = start / np.maximum(1.0 - rate * t - accel * t * t, 1e-3)
        elif kind == "steps":
            split = draw(st.integers(0, n_frames))
            column = np.where(t < split, start, start * draw(st.floats(1.0, 1.01)))
        elif kind == "constant":
            column = np.full(n_frames, start)
        else:
            seed = draw(st.integers(0, 2**32 - 1))
            column = start * (1.0 + 0.01 * np.random.default_rng(seed).normal(size=n_frames))
        column = np.clip(column, 1e-300, 1e300)
        gaps = draw(st.sampled_from(["none", "random", "few"]))
        if gaps == "random":
            seed = draw(st.integers(0, 2**32 - 1))
            column[np.random.default_rng(seed).random(n_frames) < 0.3] = np.nan
        elif gaps == "few":  # only the newest 2 or 3 samples (or fewer frames)
            column[: -draw(st.integers(2, 3))] = np.nan
        if draw(st.booleans()):
            column[-1] = abs(column[-1]) if np.isfinite(column[-1]) else start
        columns.append(column)
    return np.stack(columns, axis=1)


@settings(max_examples=300, deadline=None)
@given(scales=scale_histories(), degree=st.sampled_from([1, 2, "auto"]))
def test_tau_fit_equals_the_masked_sum_formulation(scales, degree):
    # Scales near 1e-300 overflow the squared residuals of either formulation: the reference
    # warns, the fit must not (the module promises no numpy warnings), and the bits agree.
    with np.errstate(over="ignore", invalid="ignore"):
        expected = masked_sum_tau(scales, 0.05, degree)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        actual = tau_from_scale_history(scales, 0.05, degree=degree)
    assert actual.dtype == expected.dtype
    assert actual.tobytes() == expected.tobytes(), (actual, expected)


def test_tau_fit_reproduces_an_exact_f_statistic_tie():
    """A two-level history (8 + 2 frames) whose F statistic is 10 up to rounding: the rounding
    of the masked sums decides line (τ 329 s) or parabola (86 s), and must not change."""
    steps = np.array([20.821900833603245] * 8 + [20.843654414782474] * 2)
    scales = np.full((60, 3), np.nan)
    scales[-10:, 0] = steps
    scales[-10:, 1] = steps
    scales[-10:, 2] = steps * 1.5
    expected = masked_sum_tau(scales, 1.0 / 30.0, "auto")
    assert tau_from_scale_history(scales, 1.0 / 30.0, degree="auto").tobytes() == (
        expected.tobytes()
    )


# with_span_heights ------------------------------------------------------------------------------


def painted(spans: list[tuple[float, float] | None], label: int = 1, height: int = 12):
    """The label image a renderer paints for per-column spans (rows whose centre r + 0.5 lies
    in [top, bottom]), and the (W, 2) span array."""
    labels = np.zeros((height, len(spans)), dtype=np.uint16)
    span = np.full((len(spans), 2), np.nan)
    for col, pair in enumerate(spans):
        if pair is None:
            continue
        span[col] = pair
        centres = np.arange(height) + 0.5
        labels[(centres >= pair[0]) & (centres <= pair[1]), col] = label
    return labels, span


class TestSpanHeights:
    def test_equal_spans_give_their_length_at_any_sub_pixel_position(self):
        # 5.5 rows from 2.3 to 7.8: the whole-pixel extent paints rows 2..7 (6 rows) and
        # says 6; the spans say 5.5.
        labels, span = painted([(2.3, 7.8)] * 3)
        scales = measure_label_scales(labels)
        assert scales.height_px[1] == 6.0
        got = with_span_heights(scales, labels, span)
        assert got.height_px[1] == pytest.approx(5.5, abs=1e-12)

    def test_unequal_spans_pool_like_the_second_moment(self):
        # Spans [0, 2] and [0, 4]: weights 2 and 4, means 1 and 2, so the pooled mean is 5/3;
        # E[y²] = (2·(4/12 + 1) + 4·(16/12 + 4))/6 = 4, var = 4 − 25/9 = 11/9, and the height
        # sqrt(12·11/9) = sqrt(44/3).
        labels, span = painted([(0.0, 2.0), (0.0, 4.0)])
        got = with_span_heights(measure_label_scales(labels), labels, span)
        assert got.height_px[1] == pytest.approx(math.sqrt(44.0 / 3.0), abs=1e-12)

    def test_labels_without_spans_keep_their_whole_pixel_height_and_the_rest_is_unchanged(self):
        labels, span = painted([(1.2, 6.7), None, None])
        labels[2:9, 2] = 2  # label 2 painted, but its column has no span
        scales = measure_label_scales(labels)
        got = with_span_heights(scales, labels, span)
        assert got.height_px[1] == pytest.approx(5.5, abs=1e-12)
        assert got.height_px[2] == scales.height_px[2] == 7.0
        assert np.isnan(got.height_px[0])
        for name in ("area_px", "width_px", "touches_top", "center_col_px"):
            assert np.array_equal(getattr(got, name), getattr(scales, name), equal_nan=True)
        assert not got.height_px.flags.writeable

    def test_the_bottom_edge_is_the_row_centre_plus_half_the_height(self):
        # Rule (LabelScales.bottom_row_px): centre_row + height/2. Whole pixels: rows 3..8 of
        # a 12-row image have centres 3.5..8.5, mean 6, height 6, so the bottom is row
        # coordinate 9 (row 8 spans [8, 9)). With spans [2.3, 7.8]: centre 5.05, height 5.5,
        # bottom 7.8, where the whole pixels say 8 (rows 2..7 are painted). A label of one
        # row: rows 4, bottom 5. Absent labels: NaN.
        labels = np.zeros((12, 4), dtype=np.uint16)
        labels[3:9, 0:2] = 1
        labels[4, 3] = 2
        scales = measure_label_scales(labels, max_label=3)
        assert scales.center_row_px[1] == 6.0
        assert scales.bottom_row_px.tolist()[1:3] == [9.0, 5.0]
        assert np.isnan(scales.bottom_row_px[[0, 3]]).all()
        painted_labels, span = painted([(2.3, 7.8)] * 3)
        got = with_span_heights(measure_label_scales(painted_labels), painted_labels, span)
        assert measure_label_scales(painted_labels).bottom_row_px[1] == 8.0
        assert got.center_row_px[1] == pytest.approx(5.05, abs=1e-12)
        assert got.bottom_row_px[1] == pytest.approx(7.8, abs=1e-12)
        assert not got.center_row_px.flags.writeable

    @settings(max_examples=200, deadline=None)
    @given(
        st.floats(1.0, 20.0),
        st.floats(0.0, 1.0, exclude_max=True),
        st.floats(0.0, 1.0, exclude_max=True),
        st.integers(1, 6),
    )
    def test_a_sub_pixel_shift_never_changes_the_height(self, length, start, shift, cols):
        # The step noise of whole pixels is gone: moving an object by a fraction of a row
        # changes which rows are painted (and the whole-pixel extent by up to one row) but
        # not the measured height, which is the span's length to rounding.
        heights = []
        for offset in (start, start + shift):
            labels, span = painted([(offset, offset + length)] * cols, height=24)
            heights.append(with_span_heights(measure_label_scales(labels), labels, span))
        for got in heights:
            if got.area_px[1] > 0:
                assert got.height_px[1] == pytest.approx(length, rel=1e-9)
