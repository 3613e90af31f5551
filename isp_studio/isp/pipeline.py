"""One frame through the whole ISP pipeline: perception → fields → control.

`run_pipeline(frame, params, state)` measures the scale of every label, turns the scale history
into τ and τ̇ per label, maps them through C_h into the hard field F, and runs Algorithms 1 and 2
on the horizon band. It returns every intermediate (for the studio's views) and the next state;
it never mutates its inputs.

Cost: everything before the gather works per label, not per pixel: C_h is evaluated once per
label and the images are built by indexing those per-label values with the label image. With
`full=False` only the band rows are gathered (the path used when nothing is displayed).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from .camera import PinholeCamera
from .control import (
    ControlSet,
    Decision,
    band_rows,
    control_set,
    erosion_width_px,
    sd_control,
    yaw_decay_weights,
)
from .field import ISPField
from .frame import Frame
from .params import Params
from .tau import (
    LabelScales,
    braking_adequate,
    measure_label_scales,
    tau_from_scale_history,
    tau_rate,
)
from .transforms import hard_constraint

#: Labels a state has room for before it grows (it grows by doubling, never shrinks).
_INITIAL_LABELS = 64


@dataclass(frozen=True)
class PipelineState:
    """What the pipeline remembers between frames, per label id.

    Attributes:
        scale_history: (K, L) scale per frame, oldest first, NaN where not measured.
        tau_s: (L,) the previous frame's τ per label (NaN where none).
        frames: number of frames run so far.
    """

    scale_history: np.ndarray
    tau_s: np.ndarray
    frames: int = 0


def initial_state(window_frames: int = 12, labels: int = _INITIAL_LABELS) -> PipelineState:
    """An empty state: no label has been seen."""
    return PipelineState(
        scale_history=np.full((window_frames, labels), np.nan),
        tau_s=np.full(labels, np.nan),
    )


@dataclass(frozen=True)
class PipelineOutput:
    """Every intermediate of one frame. Per-label arrays are indexed by label id.

    Attributes:
        state: the state to pass to the next frame.
        scales: the per-label scale measurement.
        tau_s: (L,) τ per label; +inf for label 0 and for labels not approaching.
        tau_rate: (L,) τ̇ per label (0 where unknown).
        hard_potential, hard_rate: (L,) C_h per label (the lookup tables of the hard field).
        band: the rows of the horizon band.
        hard_field: the full-frame hard field F, or None when run with full=False.
        control_set: Algorithm 1's result.
        decision: Algorithm 2's result, with the command.
        timings_ms: wall time of each stage, in milliseconds.
    """

    state: PipelineState
    scales: LabelScales
    tau_s: np.ndarray
    tau_rate: np.ndarray
    hard_potential: np.ndarray
    hard_rate: np.ndarray
    band: slice
    hard_field: ISPField | None
    control_set: ControlSet
    decision: Decision
    timings_ms: dict[str, float]

    @property
    def command(self):  # -> Command
        """The chosen command."""
        return self.decision.command

    def tau_image(self, labels: np.ndarray) -> np.ndarray:
        """The τ image of `labels` (float32, +inf where nothing)."""
        return np.take(self.tau_s.astype(np.float32), labels)


def _grown(state: PipelineState, labels: int, window: int) -> PipelineState:
    """`state` with room for `labels` label ids and a history of `window` frames."""
    history, tau = state.scale_history, state.tau_s
    size = history.shape[1]
    if labels > size:
        size = max(labels, 2 * size)
    if history.shape != (window, size):
        kept = history[-window:, : min(size, history.shape[1])]
        grown = np.full((window, size), np.nan)
        grown[window - kept.shape[0] :, : kept.shape[1]] = kept
        history = grown
    if tau.shape[0] != size:
        tau = np.concatenate([tau, np.full(size - tau.shape[0], np.nan)])
    return PipelineState(history, tau, state.frames)


def estimate_tau(
    scales: LabelScales,
    state: PipelineState,
    params: Params,
    *,
    dt_s: float,
) -> tuple[np.ndarray, np.ndarray, PipelineState]:
    """τ and τ̇ per label from this frame's scales and the history in `state`.

    A label is measured when it is at least `min_scale_px` tall and its vertical extent is not
    cut by the top or bottom image edge (the height is the scale; see `tau.LabelScales`).
    A label with a measurement but no history is handled by `perception.first_seen`: "block"
    sets τ = 0 (inside any hard range that starts at 0: fail safe), "ignore" sets +inf. A cut
    label keeps counting down from its last τ (τ - Δt), or is blocked if it never had one.
    """
    perception = params.perception
    window = perception.window_frames if perception.estimator == "least_squares" else 2
    count = scales.area_px.shape[0]
    state = _grown(state, count, window)
    size = state.tau_s.shape[0]

    scale = np.full(size, np.nan)
    scale[:count] = scales.height_px
    visible = np.zeros(size, dtype=bool)
    visible[:count] = scales.area_px > 0
    visible[0] = False
    cut = np.zeros(size, dtype=bool)
    cut[:count] = scales.touches_top | scales.touches_bottom
    measured = visible & ~cut & (scale >= perception.min_scale_px)
    scale[~measured] = np.nan

    history = np.concatenate([state.scale_history[1:], scale[None, :]], axis=0)
    tau = np.full(size, np.inf)
    fitted = tau_from_scale_history(history[:, measured], dt_s)
    tau[measured] = fitted

    first_seen = measured & np.isnan(tau)
    tau[first_seen] = 0.0 if perception.first_seen == "block" else np.inf
    prev = state.tau_s
    countdown = visible & cut
    with_prev = countdown & np.isfinite(prev)
    tau[with_prev] = np.maximum(prev[with_prev] - dt_s, 0.0)
    tau[countdown & ~with_prev] = 0.0
    tau[0] = np.inf

    rate = tau_rate(tau, prev, dt_s)
    rate[first_seen] = 0.0
    remembered = np.where(visible, tau, np.nan)
    return tau, rate, PipelineState(history, remembered, state.frames + 1)


def run_pipeline(
    frame: Frame, params: Params, state: PipelineState, *, full: bool = True
) -> PipelineOutput:
    """Run perception, the hard field and Algorithms 1 and 2 on one frame.

    Args:
        frame: the camera frame and the guidance command.
        params: the parameter snapshot for this frame.
        state: the state returned with the previous frame (or `initial_state()`).
        full: also build the full-frame hard field (for display); the command is the same.

    Returns:
        Every intermediate, the command and the next state.
    """
    timings: dict[str, float] = {}
    start = time.perf_counter()
    labels = frame.labels
    height, width = labels.shape
    camera = PinholeCamera.from_hfov(width, height, params.camera.hfov_deg)

    scales = measure_label_scales(labels)
    tau, rate, next_state = estimate_tau(scales, state, params, dt_s=frame.dt_s)
    lap = time.perf_counter()
    timings["perception"] = (lap - start) * 1e3

    # C_h once per label; the images are lookups of these tables.
    hard_potential, hard_rate = hard_constraint(tau, params.hard.shape(), rate)
    table_potential = hard_potential.astype(np.float32)
    table_rate = hard_rate.astype(np.float32)
    band = band_rows(
        height,
        horizon_frac=params.control.horizon_frac,
        band_height_frac=params.control.band_height_frac,
    )
    hard_field = None
    if full:
        hard_field = ISPField(np.take(table_potential, labels), np.take(table_rate, labels))
        band_potential = hard_field.potential[band]
        band_rate = hard_field.rate[band]
    else:
        band_labels = labels[band]
        band_potential = np.take(table_potential, band_labels)
        band_rate = np.take(table_rate, band_labels)
    lap2 = time.perf_counter()
    timings["fields"] = (lap2 - lap) * 1e3

    control = params.control
    weights = yaw_decay_weights(
        camera.bearings(),
        decay_left=control.yaw_decay_left,
        decay_right=control.yaw_decay_right,
    )
    cset = control_set(
        band_potential,
        band_rate,
        k_p=control.k_p,
        k_d=control.k_d,
        accel_shape=control.accel_shape.shape(),
        band_reduce=control.band_reduce,  # type: ignore[arg-type]
        erosion_width_px=erosion_width_px(width, erosion_width_frac=control.erosion_width_frac),
        erosion_edge=control.erosion_edge,  # type: ignore[arg-type]
        column_weights=weights,
    )
    decision = sd_control(
        cset,
        camera=camera,
        desired_bearing_rad=frame.desired_bearing_rad,
        desired_accel=frame.desired_accel,
        soft_shape=params.soft.shape(),
        guidance_gain=control.guidance_gain,
        control_set_gain=control.control_set_gain,
        inertia=control.inertia,
    )
    adequate = _braking_adequate_in_band(labels[band], tau, rate)
    decision = replace(decision, command=replace(decision.command, braking_adequate=adequate))
    timings["control"] = (time.perf_counter() - lap2) * 1e3
    timings["total"] = (time.perf_counter() - start) * 1e3
    return PipelineOutput(
        state=next_state,
        scales=scales,
        tau_s=tau,
        tau_rate=rate,
        hard_potential=hard_potential,
        hard_rate=hard_rate,
        band=band,
        hard_field=hard_field,
        control_set=cset,
        decision=decision,
        timings_ms=timings,
    )


def _braking_adequate_in_band(band_labels: np.ndarray, tau: np.ndarray, rate: np.ndarray) -> bool:
    """Eq. (9) on the approaching label with the smallest τ in the band (True if there is none)."""
    present = np.zeros(tau.shape[0], dtype=bool)
    present[np.unique(band_labels)] = True
    approaching = present & np.isfinite(tau) & (tau > 0)
    if not approaching.any():
        return True
    urgent = np.flatnonzero(approaching)[np.argmin(tau[approaching])]
    return bool(braking_adequate(rate[urgent]))
