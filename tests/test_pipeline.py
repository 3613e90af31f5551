"""run_pipeline: perception → fields → control on synthetic frames with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from isp_studio.isp.frame import Frame
from isp_studio.isp.params import Params
from isp_studio.isp.pipeline import initial_state, run_pipeline

WIDTH, HEIGHT, FX = 640, 480, 320.0  # 90° horizontal field of view
DT_S = 1.0 / 30.0


def render_box(
    depth_m: float,
    *,
    label: int = 1,
    half_width_m: float = 0.9,
    top_m: float = 0.5,
    bottom_m: float = 1.0,
    centre_m: float = 0.0,
) -> np.ndarray:
    """A frontal box at `depth_m` under the pinhole model, pixel-centre coverage."""
    labels = np.zeros((HEIGHT, WIDTH), dtype=np.uint16)
    centres_v = np.arange(HEIGHT) + 0.5
    centres_u = np.arange(WIDTH) + 0.5
    cx, cy = WIDTH / 2, HEIGHT / 2
    rows = (centres_v >= cy - FX * top_m / depth_m) & (centres_v <= cy + FX * bottom_m / depth_m)
    u_left = cx - FX * (centre_m + half_width_m) / depth_m
    u_right = cx - FX * (centre_m - half_width_m) / depth_m
    cols = (centres_u >= u_left) & (centres_u <= u_right)
    labels[np.ix_(rows, cols)] = label
    return labels


def frame_of(
    labels: np.ndarray, *, t_s: float = 0.0, theta_d: float = 0.0, a_d: float = 0.5
) -> Frame:
    depth = np.where(labels > 0, 1.0, np.inf).astype(np.float32)
    return Frame(
        labels=labels,
        depth_m=depth,
        t_s=t_s,
        dt_s=DT_S,
        desired_bearing_rad=theta_d,
        desired_accel=a_d,
    )


def test_free_frame_follows_the_guidance_exactly():
    out = run_pipeline(
        frame_of(np.zeros((HEIGHT, WIDTH), np.uint16), theta_d=0.2, a_d=0.4),
        Params(),
        initial_state(),
    )
    assert out.command.steer_rad == 0.2
    assert out.command.accel == pytest.approx(0.4)
    assert not out.command.blocked
    assert np.all(out.hard_field.potential == 0.0)


def test_tau_of_a_constant_speed_approach_is_accurate_and_the_box_becomes_minus_inf():
    params = Params()
    state = initial_state(params.perception.window_frames)
    speed_mps, depth_m = 5.0, 30.0
    errors = []
    blocked_seen = False
    for k in range(150):
        depth_m -= speed_mps * DT_S
        if depth_m < 2.0:
            break
        labels = render_box(depth_m)
        out = run_pipeline(frame_of(labels, t_s=k * DT_S), params, state)
        state = out.state
        tau_true = depth_m / speed_mps
        if k >= params.perception.window_frames and 0.5 <= tau_true <= 5.0:
            errors.append(abs(out.tau_s[1] - tau_true) / tau_true)
        if tau_true < 1.4 and k > params.perception.window_frames:
            # Inside C_h's range [0, 1.5] s: every pixel of the box is a hard constraint.
            assert np.isneginf(out.hard_field.potential[labels == 1]).all()
            assert np.all(out.hard_field.potential[labels == 0] == 0.0)
            blocked_seen = True
    assert blocked_seen
    assert np.median(errors) <= 0.05


def test_first_seen_label_is_blocked_by_default_and_ignored_on_request():
    labels = render_box(10.0)
    out = run_pipeline(frame_of(labels), Params(), initial_state())
    assert out.tau_s[1] == 0.0
    assert np.isneginf(out.hard_field.potential[labels == 1]).all()
    ignore = Params().replace("perception.first_seen", "ignore")
    out = run_pipeline(frame_of(labels), ignore, initial_state())
    assert out.tau_s[1] == np.inf
    assert np.all(out.hard_field.potential == 0.0)


def test_static_scene_reads_as_not_approaching():
    params = Params()
    state = initial_state()
    labels = render_box(10.0)
    for _ in range(3):
        out = run_pipeline(frame_of(labels), params, state)
        state = out.state
    assert out.tau_s[1] == np.inf
    assert np.all(out.hard_field.potential == 0.0)


def test_a_box_ahead_inside_the_hard_range_makes_the_controller_swerve():
    params = Params()
    state = initial_state()
    depth_m = 6.0
    for _ in range(12):
        depth_m -= 4.0 * DT_S  # τ ≈ 1.4 s at the end: inside [0, 1.5]
        out = run_pipeline(frame_of(render_box(depth_m), a_d=1.0), params, state)
        state = out.state
    command = out.command
    box_columns = np.flatnonzero((render_box(depth_m) > 0).any(axis=0))
    assert not command.blocked
    assert command.column not in box_columns
    assert np.isneginf(out.control_set.eroded_potential[box_columns]).all()


def test_band_only_path_gives_the_same_command_as_the_full_frame():
    params = Params()
    full_state = band_state = initial_state()
    for k in range(20):
        frame = frame_of(render_box(12.0 - 0.2 * k, centre_m=0.5), theta_d=0.1, a_d=0.8)
        full = run_pipeline(frame, params, full_state, full=True)
        band = run_pipeline(frame, params, band_state, full=False)
        full_state, band_state = full.state, band.state
        assert band.hard_field is None
        assert full.command == band.command
        np.testing.assert_array_equal(
            full.control_set.eroded_potential, band.control_set.eroded_potential
        )


def test_inputs_are_not_mutated_and_state_is_new():
    labels = render_box(8.0)
    before = labels.copy()
    state = initial_state()
    history = state.scale_history.copy()
    out = run_pipeline(frame_of(labels), Params(), state)
    np.testing.assert_array_equal(labels, before)
    np.testing.assert_array_equal(state.scale_history, history, strict=True)
    assert out.state is not state
    assert out.state.frames == 1


def test_many_labels_grow_the_state():
    labels = np.zeros((HEIGHT, WIDTH), dtype=np.uint16)
    labels[300:340, ::8] = np.arange(1, WIDTH // 8 + 1, dtype=np.uint16) + 1000
    out = run_pipeline(frame_of(labels), Params(), initial_state())
    assert out.tau_s.shape[0] >= labels.max() + 1
    assert np.all(out.tau_s[labels[300, ::8]] == 0.0)


def _span_frame(span) -> Frame:
    labels = np.zeros((6, 4), dtype=np.uint16)
    labels[1:5, 1:3] = 1
    return Frame(
        labels, np.full(labels.shape, np.inf, np.float32), 0.0, 1 / 30, column_span_px=span
    )


@pytest.mark.parametrize(
    ("span", "message"),
    [
        (np.zeros((3, 2)), r"must be a \(4, 2\) float array .* 6x4 label image\), got \(3, 2\)"),
        (np.zeros((4, 2), dtype=np.int64), r"must be a \(4, 2\) float array"),
        ([[0.0, 1.0]] * 4, r"must be a \(4, 2\) float array .*got list"),
        (np.array([[np.nan] * 2, [3.0, 2.0], [1, 5], [np.nan] * 2]), r"column 1 must be NaN or 0"),
        (np.array([[np.nan] * 2, [1, 5], [1, 6.5], [np.nan] * 2]), r"column 2 .* <= 6, got"),
        (np.array([[np.nan, 1.0], [1, 5], [1, 5], [np.nan] * 2]), r"column 0 must be NaN"),
        (np.array([[np.nan] * 2, [-0.5, 5], [1, 5], [np.nan] * 2]), r"column 1 must be NaN"),
    ],
)
def test_bad_column_spans_are_refused_naming_the_field(span, message):
    with pytest.raises(ValueError, match=r"frame\.column_span_px") as info:
        run_pipeline(_span_frame(span), Params(), initial_state())
    assert info.match(message)


def test_column_spans_change_only_the_heights():
    # Spans of exactly the painted rows (1..5, length 4) give the whole-pixel height 4 (to
    # rounding) and the same command; sub-pixel spans [1.3, 4.8] give the height 3.5.
    exact = _span_frame(np.array([[np.nan] * 2, [1.0, 5.0], [1.0, 5.0], [np.nan] * 2]))
    plain = _span_frame(None)
    a = run_pipeline(exact, Params(), initial_state())
    b = run_pipeline(plain, Params(), initial_state())
    assert b.scales.height_px[1] == 4.0
    assert a.scales.height_px[1] == pytest.approx(4.0, abs=1e-12)
    assert a.command == b.command
    soft = _span_frame(np.array([[np.nan] * 2, [1.3, 4.8], [1.3, 4.8], [np.nan] * 2]))
    got = run_pipeline(soft, Params(), initial_state())
    assert got.scales.height_px[1] == pytest.approx(3.5, abs=1e-12)
