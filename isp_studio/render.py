"""Arrays → display-ready RGB images: colormaps, the label palette and overlays.

Everything here is pure numpy/OpenCV: arrays in, new `H×W×3` RGB uint8 arrays out (what viser's
`add_image(format="jpeg")` wants). No viser import, so it can be benchmarked and tested alone.

How `-inf` is drawn: a colormap never sees an infinity. Every lookup table reserves index 0 for
`NEG_INF_RGB` (magenta); finite values are normalised over the *finite* values only and mapped onto
indices 1..255, and `-inf` pixels are sent to index 0 afterwards. So a hard constraint can never be
confused with the darkest or brightest end of the colormap.

Speed (measured on the 2-core box, 480×640): OpenCV does every per-pixel step. `applyColorMap`
with a user lookup table costs about 0.2 ms, `convertScaleAbs` 0.05 ms, `minMaxLoc` with a mask
0.06 ms; numpy boolean-mask assignment (`img[mask] = colour`) costs 1.4 ms, so it is avoided.
Images that are lookups of per-label tables (labels, τ, the hard field) are coloured per label
(a few hundred values) and gathered in one `applyColorMap` when there are at most 256 labels.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

#: Colour of `-inf` (a hard constraint) in every scalar view: it is on no colormap we use.
NEG_INF_RGB = (255, 0, 255)
#: Colour of `+inf` τ (nothing approaching, or no object).
POS_INF_RGB = (38, 38, 46)
#: Colour of a negative τ (receding object): a light grey, apart from every turbo colour.
RECEDING_RGB = (150, 150, 150)
#: Colour of label 0 (nothing hit) in placeholders and tables.
BACKGROUND_RGB = (24, 26, 32)
#: Label 0 in the label view: sky above the horizon row, ground below (for orientation only).
SKY_RGB = (30, 34, 48)
GROUND_RGB = (48, 44, 38)
#: τ values are drawn on a fixed [0, TAU_DISPLAY_MAX_S] scale so colours mean the same every frame.
TAU_DISPLAY_MAX_S = 10.0

#: Overlay colours on the camera views.
BAND_RGB = (255, 255, 255)
CHOSEN_RGB = (60, 230, 90)
DESIRED_RGB = (40, 200, 255)

_LUT_SIZE = 256


def _rgb_lut(colormap: int) -> np.ndarray:
    """A (256, 1, 3) RGB lookup table: index 0 is NEG_INF_RGB, 1..255 the OpenCV colormap."""
    ramp = np.linspace(0, 255, _LUT_SIZE - 1).astype(np.uint8).reshape(-1, 1)
    # OpenCV colormaps are BGR; flip to RGB once here, never per frame.
    colours = cv2.applyColorMap(ramp, colormap)[:, :, ::-1]
    lut = np.empty((_LUT_SIZE, 1, 3), dtype=np.uint8)
    lut[0, 0] = NEG_INF_RGB
    lut[1:] = colours
    return lut


def _diverging_lut() -> np.ndarray:
    """Blue → white → red (256, 1, 3) RGB table for signed quantities; index 0 is NEG_INF_RGB."""
    t = np.linspace(-1.0, 1.0, _LUT_SIZE - 1)
    blue = np.array([40, 90, 220], dtype=np.float64)
    white = np.array([235, 235, 235], dtype=np.float64)
    red = np.array([220, 50, 40], dtype=np.float64)
    neg = white + (blue - white) * np.clip(-t, 0, 1)[:, None]
    pos = white + (red - white) * np.clip(t, 0, 1)[:, None]
    colours = np.where(t[:, None] < 0, neg, pos)
    lut = np.empty((_LUT_SIZE, 1, 3), dtype=np.uint8)
    lut[0, 0] = NEG_INF_RGB
    lut[1:, 0] = np.round(colours).astype(np.uint8)
    return lut


#: Potentials (higher is better): viridis, dark = low potential, yellow = high.
POTENTIAL_LUT = _rgb_lut(cv2.COLORMAP_VIRIDIS)
#: Signed rates: blue negative, white zero, red positive.
RATE_LUT = _diverging_lut()
#: τ: turbo reversed so that small τ (imminent contact) is red.
TAU_LUT = np.concatenate([POTENTIAL_LUT[:1], _rgb_lut(cv2.COLORMAP_TURBO)[1:][::-1]])


def symlog(values: np.ndarray) -> np.ndarray:
    """sign(x)·log10(1 + |x|), elementwise, float32; ±inf stay ±inf and nothing warns.

    The hard field spans many decades next to its range (α·d^-β grows without bound), so a
    linear colormap would show one colour; the symmetric log keeps sign and order.

    Images (2-D) take OpenCV's vectorised log of 1 + |x|: numpy's log1p has no SIMD kernel
    and cost 10-12 ms on a 640×480 field here, `cv2.log` about 1 ms. The two differ by less
    than 1e-6 (what float32 resolves near 1, irrelevant to a colour).
    """
    x = np.asarray(values, dtype=np.float32)
    out = np.abs(x)
    if x.ndim != 2 or x.size == 0:
        np.log1p(out, out=out)
    else:
        infinite = np.isinf(x)
        # cv2.log leaves infinities undefined: take the log of the largest float there and
        # put ±inf back afterwards.
        np.minimum(out, np.finfo(np.float32).max, out=out)
        out += np.float32(1.0)
        out = np.ascontiguousarray(out)
        cv2.log(out, out)
        if infinite.any():
            cv2.copyTo(np.abs(x), infinite.view(np.uint8), out)
    out *= np.float32(1.0 / math.log(10.0))
    np.copysign(out, x, out=out)
    return out


def finite_range(values: np.ndarray) -> tuple[float, float] | None:
    """(min, max) over the finite values of `values`, or None if none is finite."""
    flat = np.asarray(values, dtype=np.float32)
    if flat.ndim == 1:
        flat = flat.reshape(1, -1)
    finite = np.isfinite(flat)
    if not finite.any():
        return None
    lo, hi, _, _ = cv2.minMaxLoc(flat, finite.view(np.uint8))
    return float(lo), float(hi)


def _to_indices(values: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Finite values → uint8 indices 1..255 over [lo, hi] (clipped); -inf and NaN → 0.

    +inf goes to 255 (the top of the range); callers that give +inf a meaning of its own handle
    it per label (see `tau_colors`).
    """
    x = np.asarray(values, dtype=np.float32)
    if x.ndim == 1:
        x = x.reshape(1, -1)
    span = hi - lo
    scale = 254.0 / span if span > 0 else 0.0
    offset = 1.0 - lo * scale if span > 0 else 128.0
    # Clip in float first: convertScaleAbs takes |a·x + b|, so values below lo (and -inf) would
    # otherwise fold back onto the colormap. NaN → 0 by the comparison below.
    clipped = np.clip(x, lo, hi)
    indices = cv2.convertScaleAbs(clipped, alpha=scale, beta=offset)
    # Paint -inf first: send it to index 0 (NEG_INF_RGB) by a cheap 0/1 multiply, never a mask
    # assignment (1.4 ms).
    finite_or_pos = (x > -np.inf).view(np.uint8)
    np.multiply(indices, finite_or_pos, out=indices)
    return indices


def scalar_image(
    values: np.ndarray,
    lut: np.ndarray,
    *,
    value_range: tuple[float, float] | None = None,
) -> tuple[np.ndarray, tuple[float, float] | None]:
    """Colour a 2-D float array; -inf is NEG_INF_RGB, finite values use `lut[1:]`.

    Args:
        values: (H, W) float array, finite or -inf (NaN counts as -inf).
        lut: a (256, 1, 3) table from this module.
        value_range: the [lo, hi] mapped onto the colormap; default: the finite min and max.

    Returns:
        (rgb, value_range): the (H, W, 3) uint8 RGB image and the range used (None if no value
        is finite).
    """
    if value_range is None:
        value_range = finite_range(values)
    lo, hi = value_range if value_range is not None else (0.0, 1.0)
    indices = _to_indices(values, lo, hi)
    return cv2.applyColorMap(indices, lut), value_range


def table_colors(
    table: np.ndarray,
    lut: np.ndarray,
    *,
    value_range: tuple[float, float] | None = None,
) -> tuple[np.ndarray, tuple[float, float] | None]:
    """Colour a per-label table (L,) like `scalar_image`; returns ((L, 3) uint8, range)."""
    rgb, used = scalar_image(np.asarray(table).reshape(1, -1), lut, value_range=value_range)
    return rgb[0], used


def tau_colors(tau_s: np.ndarray) -> np.ndarray:
    """(L, 3) RGB per label for τ: [0, TAU_DISPLAY_MAX_S] on TAU_LUT, +inf and receding apart."""
    tau = np.asarray(tau_s, dtype=np.float32)
    clipped = np.clip(np.nan_to_num(tau, nan=0.0, posinf=TAU_DISPLAY_MAX_S), 0.0, TAU_DISPLAY_MAX_S)
    rgb, _ = table_colors(clipped, TAU_LUT, value_range=(0.0, TAU_DISPLAY_MAX_S))
    rgb[np.isposinf(tau)] = POS_INF_RGB
    rgb[tau < 0] = RECEDING_RGB
    return rgb


def label_palette(count: int) -> np.ndarray:
    """(count, 3) distinct RGB colours, label 0 = BACKGROUND_RGB (golden-ratio hue steps)."""
    ids = np.arange(count)
    hue = (ids * 0.618033988749895) % 1.0
    hsv = np.stack(
        [hue * 180.0, np.full(count, 170.0), 150.0 + 90.0 * ((ids * 7) % 3) / 2.0], axis=1
    )
    rgb = cv2.cvtColor(hsv.astype(np.uint8).reshape(-1, 1, 3), cv2.COLOR_HSV2RGB).reshape(-1, 3)
    if count:
        rgb[0] = BACKGROUND_RGB
    return rgb


def gather(table_rgb: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """The (H, W, 3) image `table_rgb[labels]` for a (L, 3) per-label colour table.

    Labels beyond the table are drawn as label 0 would be.
    """
    count = table_rgb.shape[0]
    if count <= _LUT_SIZE:
        lut = np.zeros((_LUT_SIZE, 1, 3), dtype=np.uint8)
        lut[:count, 0] = table_rgb
        # A uint16 → uint8 cast wraps; it is exact here because every label is < count <= 256.
        return cv2.applyColorMap(labels.astype(np.uint8), lut)
    return np.take(table_rgb, np.minimum(labels, count - 1), axis=0)


def gather_values(table: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """The (H, W) float32 image `table[labels]` of a per-label value table (L,), L > every label.

    With at most 256 labels it is one `cv2.LUT` (about 0.3 ms at 640×480 where `np.take` of a
    uint16 image costs 1.5-7 ms here); the uint16 → uint8 cast is exact for labels below 256.
    """
    values = np.asarray(table, dtype=np.float32)
    count = values.shape[0]
    if count <= _LUT_SIZE:
        lut = np.zeros(_LUT_SIZE, dtype=np.float32)
        lut[:count] = values
        return cv2.LUT(labels.astype(np.uint8), lut)
    return np.take(values, labels)


def sky_and_ground(height_px: int, width_px: int, horizon_row: float) -> np.ndarray:
    """The backdrop of the label view: SKY_RGB above `horizon_row`, GROUND_RGB below."""
    image = np.empty((height_px, width_px, 3), dtype=np.uint8)
    split = int(np.clip(round(horizon_row), 0, height_px))
    image[:split] = SKY_RGB
    image[split:] = GROUND_RGB
    return image


def label_image(labels: np.ndarray, palette: np.ndarray, backdrop: np.ndarray) -> np.ndarray:
    """The label image in `palette` colours, with label 0 showing `backdrop` (same size)."""
    image = gather(palette, labels)
    # cv2.copyTo with a mask: ~0.2 ms, where a numpy boolean assignment costs ~1.4 ms.
    cv2.copyTo(backdrop, (labels == 0).view(np.uint8), image)
    return image


class LabelColours:
    """Label images in the 3-D world's colours on a sky-and-ground backdrop, whole or cropped.

    Keeps the palette (grown when a frame has more labels) and the backdrop of the last image
    size, so a frame costs one gather and one masked copy.
    """

    def __init__(self) -> None:
        self._palette = label_palette(256)
        self._backdrop = sky_and_ground(0, 0, 0.0)

    def image(self, labels: np.ndarray, count: int, rows: slice | None = None) -> np.ndarray:
        """The label image of `labels` (H, W) with `count` labels, or of its `rows` only."""
        if count > self._palette.shape[0]:
            self._palette = label_palette(max(count, 2 * self._palette.shape[0]))
        if self._backdrop.shape[:2] != labels.shape:
            # The camera is centred (cy = H/2): its horizon is the middle row.
            self._backdrop = sky_and_ground(*labels.shape, labels.shape[0] / 2)
        rows = rows if rows is not None else slice(0, labels.shape[0])
        return label_image(labels[rows], self._palette[:count], self._backdrop[rows])


def rows_image(
    profile: np.ndarray,
    height_px: int,
    lut: np.ndarray,
    *,
    value_range: tuple[float, float] | None = None,
) -> tuple[np.ndarray, tuple[float, float] | None]:
    """A per-column profile (W,) broadcast down `height_px` rows and coloured (bias fields)."""
    row, used = scalar_image(np.asarray(profile).reshape(1, -1), lut, value_range=value_range)
    return np.ascontiguousarray(np.broadcast_to(row, (height_px, row.shape[1], 3))), used


def draw_overlay(
    image: np.ndarray,
    *,
    band: slice,
    chosen_column: int,
    desired_column: int,
    first_row: int = 0,
) -> np.ndarray:
    """Draw the band's edges, the desired column (dashed) and the chosen column, in place.

    `image` shows the camera's rows from `first_row` on (a crop) and `band` is in the camera's
    rows: a crop's lines are the whole image's, dashes included. A chosen column of -1
    (blocked) draws no chosen line. Returns `image`.
    """
    height, width = image.shape[:2]
    top = max(0, min(band.start - first_row, height - 1))
    bottom = max(0, min(band.stop - 1 - first_row, height - 1))
    image[top, :] = BAND_RGB
    image[bottom, :] = BAND_RGB
    if 0 <= desired_column < width:
        # Dashed: every other 6-pixel run, so the chosen line stays visible when they coincide.
        dashes = ((np.arange(height) + first_row) // 6) % 2 == 0
        image[dashes, desired_column] = DESIRED_RGB
    if 0 <= chosen_column < width:
        lo, hi = max(0, chosen_column - 1), min(width, chosen_column + 2)
        image[:, lo:hi] = CHOSEN_RGB
    return image


def blank(height_px: int = 480, width_px: int = 640) -> np.ndarray:
    """A background-coloured placeholder image."""
    image = np.empty((height_px, width_px, 3), dtype=np.uint8)
    image[:] = BACKGROUND_RGB
    return image
