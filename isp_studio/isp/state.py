"""What the pipeline remembers between frames (`PipelineState`) and how it grows.

A state is immutable: `run_pipeline` returns the next one. Per-label arrays are indexed by label
id and grow by doubling when a frame shows a larger id (`grown`); they never shrink.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .course import COURSE_WINDOW_FRAMES

#: Labels a state has room for before it grows (it grows by doubling, never shrinks).
_INITIAL_LABELS = 64


@dataclass(frozen=True)
class PipelineState:
    """What the pipeline remembers between frames, per label id.

    Attributes:
        scale_history: (K, L) scale per frame, oldest first, NaN where not measured.
        tau_s: (L,) the previous frame's τ per label (NaN where none).
        frames: number of frames run so far.
        bearing_history: (COURSE_WINDOW_FRAMES, L) heading-stabilised bearing of each label's
            centre in the band, oldest first, NaN where absent (see `course`).
        edge_side: (L,) int8, the image edge each label touched in the previous frame (-1 left,
            +1 right, 0 neither).
        edge_hold_s: (left, right) time the steering stays off that side because a near
            object left the image there (`control.edge_memory_s`, run down at
            `guards.edge_hold_rate` of the ego's speed).
        edge_reach: (left, right) the part of that half of the image held, from its edge (0 to
            1, `guards.edge_reach`); 0 where the side is not held.
        odometry: the ego's recent poses and the labels' camera bearings, for the "odometry"
            τ estimator (None until it first runs).
        coasted_tau_s: (L,) each label's latest measured τ, advanced at τ̇ = −1 (constant
            velocity) over the frames since; NaN where never measured. The τ of a label whose
            scale cannot be measured now (cut by the image edge), for the course test.
        coast_age_s: (L,) time since that measurement [s] (+inf where never measured).
        course_weight: (L,) each label's course weight in the latest frame it was seen whole
            across (in view, touching neither the left nor the right edge; 0 where never).
        course_age_s: (L,) time since that frame [s] (+inf where never).
        exited_side: (L,) bool, the label left the image through its left or right edge and has
            not been seen since.
    """

    scale_history: np.ndarray
    tau_s: np.ndarray
    frames: int = 0
    bearing_history: np.ndarray | None = None
    edge_side: np.ndarray | None = None
    edge_hold_s: tuple[float, float] = (0.0, 0.0)
    edge_reach: tuple[float, float] = (0.0, 0.0)
    odometry: Odometry | None = None
    coasted_tau_s: np.ndarray | None = None
    coast_age_s: np.ndarray | None = None
    course_weight: np.ndarray | None = None
    course_age_s: np.ndarray | None = None
    exited_side: np.ndarray | None = None


@dataclass(frozen=True)
class Odometry:
    """The ego's motion over the τ window, dead-reckoned from the frames' speed and heading.

    Attributes:
        xy_m: (K, 2) ego position per frame in a frame fixed at the start of the run, oldest
            first, NaN before the first frame. Frame k's `speed_mps` is the speed driven since
            frame k−1 (what odometry reports), so p_k = p_{k−1} + v_k·Δt·(cos, sin) of the mean
            of the two headings.
        heading_rad: (K,) ego heading per frame (unwrapped: consecutive values differ by less
            than π), NaN before the first frame.
        bearing_rad: (K, L) camera bearing of each label's mean pixel column per frame, NaN
            where the label was not seen.
    """

    xy_m: np.ndarray
    heading_rad: np.ndarray
    bearing_rad: np.ndarray


def initial_state(window_frames: int = 12, labels: int = _INITIAL_LABELS) -> PipelineState:
    """An empty state: no label has been seen."""
    return PipelineState(
        scale_history=np.full((window_frames, labels), np.nan),
        tau_s=np.full(labels, np.nan),
    )


def _resized(array: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """`array` (2-D, oldest row first) as (rows, cols): its newest rows and first columns kept,
    the rest NaN."""
    kept = array[-rows:, :cols]
    out = np.full((rows, cols), np.nan)
    out[rows - kept.shape[0] :, : kept.shape[1]] = kept
    return out


def grown(state: PipelineState, labels: int, window: int) -> PipelineState:
    """`state` with room for `labels` label ids and a history of `window` frames."""
    history, tau = state.scale_history, state.tau_s
    size = history.shape[1]
    if labels > size:
        size = max(labels, 2 * size)
    if history.shape != (window, size):
        history = _resized(history, window, size)
    if tau.shape[0] != size:
        tau = np.concatenate([tau, np.full(size - tau.shape[0], np.nan)])
    bearings = state.bearing_history
    if bearings is None:
        bearings = np.full((COURSE_WINDOW_FRAMES, size), np.nan)
    elif bearings.shape[1] != size:
        bearings = _resized(bearings, bearings.shape[0], size)
    odometry = state.odometry
    if odometry is not None and odometry.bearing_rad.shape != (window, size):
        odometry = Odometry(
            _resized(odometry.xy_m, window, 2),
            _resized(odometry.heading_rad[:, np.newaxis], window, 1)[:, 0],
            _resized(odometry.bearing_rad, window, size),
        )
    coasted, age = state.coasted_tau_s, state.coast_age_s
    if coasted is None or age is None:
        coasted, age = np.full(size, np.nan), np.full(size, np.inf)
    elif coasted.shape[0] != size:
        coasted = np.concatenate([coasted, np.full(size - coasted.shape[0], np.nan)])
        age = np.concatenate([age, np.full(size - age.shape[0], np.inf)])
    return PipelineState(
        history,
        tau,
        state.frames,
        bearings,
        odometry=odometry,
        coasted_tau_s=coasted,
        coast_age_s=age,
        course_weight=padded(state.course_weight, size, 0.0),
        course_age_s=padded(state.course_age_s, size, np.inf),
        exited_side=padded(state.exited_side, size, False),
    )


def padded(array: np.ndarray | None, size: int, fill: float | bool) -> np.ndarray:
    """`array` (1-D) extended with `fill` to `size` entries; all `fill` when None."""
    if array is None:
        return np.full(size, fill)
    if array.shape[0] >= size:
        return array
    return np.concatenate([array, np.full(size - array.shape[0], fill, dtype=array.dtype)])
