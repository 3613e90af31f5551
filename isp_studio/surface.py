"""The decision surface F* of one tick, stage by stage, for display: what the controller uses.

The pipeline decides on a per-column profile of the horizon band, built in this order
(`isp/pipeline.py`, `isp/control.py`):

1. `raw`: the band of the hard field F reduced per column (min or mean);
2. `yaw`: × the yaw-decay weights (Lemma 2's w·F: off-axis hazards count less);
3. `margins`: every object in the band painted over its columns widened by its hazard margin;
4. `eroded`: the min-filter w_θ;
5. `edge`: the part of the image held by the edge memory set to −∞;
6. `h`: + the guidance and control-set biases: H, the profile the column is chosen on.

After the choice, objects on a collision course may cap the command's acceleration (the course
cap): it changes no column, only the accel, and is reported as `course_cap`.

`decision_surface(tick, params)` rebuilds the stages from what the pipeline returned (the
weighted band, the widened profile, the final eroded profile, H): stages 1, 2 and 4 are
recomputed with the same public functions of `isp.control`, the others are the pipeline's own
arrays. Only reads; nothing here imports viser, so it is tested alone.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from . import render
from .isp.camera import PinholeCamera
from .isp.control import erode_profile, erosion_width_px, reduce_band, yaw_decay_weights
from .isp.params import Params
from .runtime import Tick

#: Why a column of H is −∞, the first stage that made it so (`Surface.cause`).
CAUSE_FINITE = 0
CAUSE_FIELD = 1
CAUSE_MARGINS = 2
CAUSE_EROSION = 3
CAUSE_EDGE_MEMORY = 4
CAUSE_NAMES = {
    CAUSE_FIELD: "F itself",
    CAUSE_MARGINS: "hazard margins",
    CAUSE_EROSION: "erosion",
    CAUSE_EDGE_MEMORY: "edge memory",
}


@dataclass(frozen=True)
class Surface:
    """The stages of the decision profile of one tick, each (W,) float64.

    Attributes:
        raw, yaw, margins, eroded, edge, h: the stages listed in the module docstring.
        weights: the yaw-decay weights (W,), finite and > 0.
        cause: (W,) int8, the first stage that made the column −∞ (CAUSE_*; 0 if finite).
        margin_cols, erosion_cols, edge_cols: (W,) bool, the columns each rule lowered.
        course_cols: (W,) bool, band columns showing an object on a collision course.
        course_cap: the acceleration the course cap left the command, or None if it did not
            bind.
        allowed_accel: the accel the chosen column allowed before the cap (None if blocked).
    """

    raw: np.ndarray
    yaw: np.ndarray
    margins: np.ndarray
    eroded: np.ndarray
    edge: np.ndarray
    h: np.ndarray
    weights: np.ndarray
    cause: np.ndarray
    margin_cols: np.ndarray
    erosion_cols: np.ndarray
    edge_cols: np.ndarray
    course_cols: np.ndarray
    course_cap: float | None
    allowed_accel: float | None

    def neg_inf_by(self, cause: int) -> int:
        """Columns of H that `cause` (a CAUSE_* value) made −∞."""
        return int(np.count_nonzero(self.cause == cause))


@lru_cache(maxsize=8)
def _weights(
    width_px: int, height_px: int, hfov_deg: float, decay_left: float, decay_right: float
) -> np.ndarray:
    camera = PinholeCamera.from_hfov(width_px, height_px, hfov_deg)
    weights = yaw_decay_weights(camera.bearings(), decay_left=decay_left, decay_right=decay_right)
    weights.flags.writeable = False
    return weights


#: A later stage lowered a column only if it is lower by more than this relative amount: the
#: stages recomputed here in float64 differ from the pipeline's float32 ones in the last bits.
LOWERED_RTOL = 1e-5


def _lowered(after: np.ndarray, before: np.ndarray) -> np.ndarray:
    # -inf < -inf is False, and isclose(-inf, -inf) is True: a column already -inf was not
    # lowered by the later stage.
    with np.errstate(invalid="ignore"):
        return (after < before) & ~np.isclose(after, before, rtol=LOWERED_RTOL, atol=0.0)


def decision_surface(tick: Tick, params: Params) -> Surface:
    """The stages of `tick`'s decision profile under `params` (the parameters it used)."""
    out = tick.output
    labels = tick.frame.labels
    height, width = labels.shape
    control = params.control
    band = out.band
    if out.hard_field is not None:
        band_potential = out.hard_field.potential[band]
        band_rate = out.hard_field.rate[band]
    else:
        band_labels = labels[band]
        band_potential = np.take(out.hard_potential.astype(np.float32), band_labels)
        band_rate = np.take(out.hard_rate.astype(np.float32), band_labels)
    raw, _ = reduce_band(band_potential, band_rate, how=control.band_reduce)
    raw = raw.astype(np.float64)
    weights = _weights(
        width, height, params.camera.hfov_deg, control.yaw_decay_left, control.yaw_decay_right
    )
    yaw = raw * weights  # -inf · w stays -inf (w > 0)
    cset = out.control_set
    margins = np.asarray(cset.band_potential, dtype=np.float64)
    eroded, _ = erode_profile(
        margins,
        np.asarray(cset.band_rate, dtype=np.float64),
        width_px=erosion_width_px(width, erosion_width_frac=control.erosion_width_frac),
        edge=control.erosion_edge,
    )
    edge = np.asarray(cset.eroded_potential, dtype=np.float64)
    h = np.asarray(out.decision.h_profile, dtype=np.float64)

    cause = np.zeros(width, dtype=np.int8)
    for stage, code in (
        (edge, CAUSE_EDGE_MEMORY),
        (eroded, CAUSE_EROSION),
        (margins, CAUSE_MARGINS),
        (yaw, CAUSE_FIELD),
    ):
        # From the last stage back: the earliest stage that is -inf wins.
        cause[np.isneginf(stage)] = code
    cause[np.isfinite(h)] = CAUSE_FINITE

    course_cols = np.zeros(width, dtype=bool)
    if out.on_course is not None and out.on_course.any():
        on_course = out.on_course
        band_labels = labels[band]
        inside = band_labels < on_course.shape[0]
        hit = np.zeros(band_labels.shape, dtype=bool)
        hit[inside] = on_course[band_labels[inside]]
        course_cols = hit.any(axis=0)

    command = tick.command
    allowed = None
    cap = None
    if command.column >= 0:
        a_max = float(cset.a_max[command.column])
        allowed = float(np.clip(tick.frame.desired_accel, cset.a_min, a_max))
        if command.accel < allowed:
            cap = float(command.accel)
    return Surface(
        raw=raw,
        yaw=yaw,
        margins=margins,
        eroded=eroded,
        edge=edge,
        h=h,
        weights=np.asarray(weights),
        cause=cause,
        margin_cols=_lowered(margins, yaw),
        erosion_cols=_lowered(eroded, margins),
        edge_cols=_lowered(edge, eroded),
        course_cols=course_cols,
        course_cap=cap,
        allowed_accel=allowed,
    )


#: Height of each layer strip in the F* image [px].
STRIP_PX = 4

#: The toggleable layers of F*: (key, label, strip colour or None for chart-only layers).
LAYERS: tuple[tuple[str, str, tuple[int, int, int] | None], ...] = (
    ("yaw", "yaw weights", None),
    ("margins", "hazard margins", (255, 146, 43)),
    ("erosion", "erosion", (250, 220, 60)),
    ("edge", "edge memory", (170, 170, 180)),
    ("biases", "biases → H", None),
    ("course", "course cap", (230, 50, 50)),
)
LAYER_RGB = {key: rgb for key, _, rgb in LAYERS if rgb is not None}


def surface_image(
    tick_field: np.ndarray,
    surface: Surface,
    bias: np.ndarray,
    *,
    rows: slice,
    band: slice,
    layers: frozenset[str],
) -> tuple[np.ndarray, tuple[float, float] | None]:
    """The F* image of the rows `rows` (RGB) and the finite range its colours span.

    `tick_field` is the hard field's potential over `rows`: w·F + the biases outside the band,
    H in the band rows, symlog on viridis (magenta = −∞). Each layer in `layers` with a strip
    colour paints a strip: just above the band (margins, erosion, edge memory, bottom to top),
    dim over the columns the rule lowered and in full colour where it made them −∞; or, for the
    course, just below the band over the columns of objects on a collision course.
    """
    weights = surface.weights.astype(np.float32)
    values = tick_field * weights[None, :] + bias.astype(np.float32)[None, :]
    top, bottom = band.start - rows.start, band.stop - rows.start
    values[top:bottom] = surface.h.astype(np.float32)[None, :]
    rgb, value_range = render.scalar_image(render.symlog(values), render.POTENTIAL_LUT)
    strips = (
        ("margins", surface.margin_cols),
        ("erosion", surface.erosion_cols),
        ("edge", surface.edge_cols),
    )
    causes = {
        "margins": CAUSE_MARGINS,
        "erosion": CAUSE_EROSION,
        "edge": CAUSE_EDGE_MEMORY,
    }
    row = top - 1
    for key, columns in strips:
        if key in layers:
            lo = max(0, row - STRIP_PX)
            # Dim where the rule only lowered the column, full colour where it made it -inf.
            dim = tuple(int(0.4 * c) for c in LAYER_RGB[key])
            rgb[lo:row, columns] = dim
            rgb[lo:row, surface.cause == causes[key]] = LAYER_RGB[key]
        row -= STRIP_PX + 1
    if "course" in layers and surface.course_cols.any():
        lo = bottom + 1
        rgb[lo : lo + STRIP_PX, surface.course_cols] = LAYER_RGB["course"]
    return render.draw_overlay(
        rgb, band=slice(top, bottom), chosen_column=-1, desired_column=-1
    ), value_range


#: Rows kept above and below the band in the cropped images, as a fraction of the image height:
#: objects cross the band near the horizon, the rest of a 640×480 frame is sky and ground.
CROP_MARGIN_FRAC = 0.035
#: At least the three layer strips above the band fit in the margin.
MIN_MARGIN_PX = 3 * (STRIP_PX + 1) + 1


def crop_rows(band: slice, height_px: int, margin_frac: float = CROP_MARGIN_FRAC) -> slice:
    """The rows the overview shows: the band and a margin of max(margin_frac·H, MIN_MARGIN_PX)
    rows on each side, inside the image."""
    margin = max(round(margin_frac * height_px), MIN_MARGIN_PX)
    return slice(max(0, band.start - margin), min(height_px, band.stop + margin))
