"""The input of one pipeline step: what the camera saw and what guidance asks for."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Frame:
    """One camera frame and the guidance command u^d = <θ_d, a_d> for it.

    Attributes:
        labels: (H, W) uint16 label image; 0 is "nothing", any other value one object.
        depth_m: (H, W) float32 depth along the optical axis; +inf where nothing was hit.
        t_s: simulation time of the frame.
        dt_s: time since the previous frame (> 0).
        desired_bearing_rad: θ_d, bearing of the goal, positive to the left.
        desired_accel: a_d, normalised acceleration the guidance asks for.
        speed_mps: the ego's forward speed from odometry: the speed driven since the previous
            frame. The "odometry" τ estimator integrates it into the ego's travel.
        heading_rad: the ego's heading from odometry; the pipeline uses it only to take the
            ego's own rotation out of the image motion (bearings and scales) of objects.
        true_tau_s: ground-truth τ [s] per label id (depth / closing speed along the optical
            axis), for labels in view; only metrics read it, never the pipeline.
        column_span_px: optional (W, 2) float64, per column the sub-pixel top and bottom row
            coordinates (row r spans [r, r + 1)) of the object seen in that column, clipped
            to the image, NaN where none: the column moments of a soft segmentation mask for
            an image with one object per column. When given, the pipeline measures each
            label's height from it instead of from whole pixels.
    """

    labels: np.ndarray
    depth_m: np.ndarray
    t_s: float
    dt_s: float
    desired_bearing_rad: float = 0.0
    desired_accel: float = 0.0
    speed_mps: float = 0.0
    heading_rad: float = 0.0
    true_tau_s: dict[int, float] = field(default_factory=dict)
    column_span_px: np.ndarray | None = None
