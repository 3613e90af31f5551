"""A pinhole camera with square pixels: image columns <-> bearings, image rows <-> ground range.

Conventions (docs/conventions.md):

- Image axes: row 0 at the top, column 0 at the left. The optical axis is horizontal (zero pitch
  and roll) and passes through the principal point `(cx_px, cy_px)`.
- Continuous image coordinates `(u, v)` put pixel `(row r, column c)` on the square
  `[c, c + 1) x [r, r + 1)`, so its centre is `(c + 0.5, r + 0.5)`. A camera-frame point
  `(X left, Y up, Z forward)` projects to `u = cx - fx*X/Z`, `v = cy - fx*Y/Z`.
- **Columns** are given and returned as *column indices*: integer `c` is the centre of column `c`
  (pixel-centre convention), a float column `c` is the continuous coordinate `u = c + 0.5`, and the
  image spans columns `[-0.5, W - 0.5]`. Hence `bearing(col) = atan2(cx - (col + 0.5), fx)`.
- **Rows** are given and returned as the continuous coordinate `v` itself: pixel row `r` spans
  `[r, r + 1)`, its centre is `r + 0.5` and the row index holding `v` is `floor(v)`.
- Bearings are radians, **positive to the left** (counter-clockwise seen from above, like yaw).
- "Depth" and "range" are forward distances along the optical axis (the Z coordinate), not
  Euclidean distances.

Every method is vectorised over numpy arrays (float64 out) and never emits a numpy warning;
out-of-domain inputs raise `ValueError` naming the offending value.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import cast

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["MIN_AXIS_COS", "PinholeCamera"]

#: A direction this close to 90° off the optical axis (cos below this) is not used where a
#: bearing is turned into the current camera orientation: its depth along the axis is near 0,
#: and its scale correction (`pipeline.stabilised_scales`) or lateral offset tan θ
#: (`course.current_bearing_rate`) explodes there.
MIN_AXIS_COS = 0.1


def _as_float64(value: ArrayLike) -> np.ndarray:
    return np.asarray(value, dtype=np.float64)


def _result(out: np.ndarray) -> np.ndarray | np.float64:
    """Return a numpy scalar for 0-d results (like a ufunc), the array otherwise."""
    return out[()]


def _first(values: np.ndarray, bad: np.ndarray) -> float:
    """The first offending element, for error messages."""
    return float(values[bad].flat[0])


def _check_positive_scalar(name: str, value: float) -> float:
    value = float(value)
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"{name} must be finite and > 0, got {value!r}")
    return value


@dataclass(frozen=True)
class PinholeCamera:
    """An ideal pinhole camera with square pixels (fy = fx) and a horizontal optical axis.

    Attributes:
        width_px: image width W in pixels (> 0).
        height_px: image height H in pixels (> 0).
        fx_px: focal length in pixels (finite, > 0); also the vertical focal length.
        cx_px: principal point, continuous column coordinate u (W/2 for a centred camera).
        cy_px: principal point, continuous row coordinate v (H/2 for a centred camera).

    Raises:
        ValueError: if a size is not a positive integer, `fx_px` is not finite and > 0, or
            `cx_px`/`cy_px` is not finite. The message names the field.
    """

    width_px: int
    height_px: int
    fx_px: float
    cx_px: float
    cy_px: float

    def __post_init__(self) -> None:
        for name in ("width_px", "height_px"):
            size = getattr(self, name)
            # bool is an Integral too, but `True` pixels is a bug, not a size.
            if isinstance(size, bool) or not isinstance(size, numbers.Integral) or size <= 0:
                raise ValueError(f"{name} must be a positive integer, got {size!r}")
            object.__setattr__(self, name, int(size))
        object.__setattr__(self, "fx_px", _check_positive_scalar("fx_px", self.fx_px))
        for name in ("cx_px", "cy_px"):
            centre = float(getattr(self, name))
            if not math.isfinite(centre):
                raise ValueError(f"{name} must be finite, got {centre!r}")
            object.__setattr__(self, name, centre)

    @classmethod
    def from_hfov(cls, width_px: int, height_px: int, hfov_deg: float) -> PinholeCamera:
        """A centred camera whose image spans `hfov_deg` horizontally, edge to edge.

        `fx = (W/2) / tan(hfov/2)`, `cx = W/2`, `cy = H/2`, so the left image edge (column
        -0.5) has bearing +hfov/2 and the right edge (column W - 0.5) has -hfov/2.

        Raises:
            ValueError: if `hfov_deg` is not finite and in the open interval (0, 180), or a
                size is invalid.
        """
        hfov_deg = float(hfov_deg)
        if not (math.isfinite(hfov_deg) and 0.0 < hfov_deg < 180.0):
            raise ValueError(f"hfov_deg must be finite and in (0, 180), got {hfov_deg!r}")
        if isinstance(width_px, bool) or not isinstance(width_px, numbers.Integral):
            raise ValueError(f"width_px must be a positive integer, got {width_px!r}")
        fx_px = (width_px / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
        return cls(width_px, height_px, fx_px, width_px / 2.0, height_px / 2.0)

    # Columns <-> bearings ---------------------------------------------------------------------

    def column_bearing(self, col: ArrayLike) -> np.ndarray | np.float64:
        """Bearing [rad] of the ray through column `col` (positive to the left).

        `atan2(cx - (col + 0.5), fx)`: integer `col` is the centre of that column; float columns
        are allowed (the left image edge is -0.5). The result lies in (-pi/2, pi/2) for finite
        columns; +-inf columns give -+pi/2 and NaN gives NaN.
        """
        col_arr = _as_float64(col)
        return _result(np.arctan2(self.cx_px - (col_arr + 0.5), self.fx_px))

    def bearing_column(self, bearing_rad: ArrayLike) -> np.ndarray | np.float64:
        """Float column whose ray has bearing `bearing_rad`: the exact inverse of column_bearing.

        `cx - fx*tan(bearing) - 0.5`. The result is not clipped to the image (bearings outside
        the field of view give columns outside [-0.5, W - 0.5]); see `column_of_bearing`.

        Raises:
            ValueError: if a bearing is not finite or |bearing| >= pi/2 (the ray never meets
                the image plane).
        """
        bearing = _as_float64(bearing_rad)
        bad = ~(np.abs(bearing) < np.pi / 2.0)  # also catches NaN
        if bad.any():
            raise ValueError(
                "bearing_rad must be finite with |bearing| < pi/2 to meet the image plane, got "
                f"{_first(bearing, bad)!r}"
            )
        return _result(self.cx_px - self.fx_px * np.tan(bearing) - 0.5)

    def column_of_bearing(self, bearing_rad: ArrayLike) -> np.ndarray | np.intp:
        """Nearest integer column to `bearing_rad`, clipped into [0, W - 1].

        Any finite bearing is accepted (a goal may lie behind the robot): it is first wrapped
        into [-pi, pi]; bearings outside the field of view map to the image edge on their side
        (positive, i.e. left: column 0; negative: column W - 1). Halfway cases round up (column
        c owns the float columns [c - 0.5, c + 0.5)).

        Returns:
            An `np.intp` for a scalar bearing, else an `np.intp` array of the same shape.

        Raises:
            ValueError: if a bearing is not finite.
        """
        bearing = _as_float64(bearing_rad)
        bad = ~np.isfinite(bearing)
        if bad.any():
            raise ValueError(f"bearing_rad must be finite, got {_first(bearing, bad)!r}")
        # Wrap only where needed, so that in-range bearings keep their exact value.
        bearing = np.where(
            np.abs(bearing) > np.pi, np.arctan2(np.sin(bearing), np.cos(bearing)), bearing
        )
        in_view = np.abs(bearing) < np.pi / 2.0
        tan_in_view = np.tan(np.where(in_view, bearing, 0.0))
        col = self.cx_px - self.fx_px * tan_in_view - 0.5
        # Clip in float before the integer cast: tan near pi/2 is ~1e16 and would overflow intp
        # once multiplied by fx.
        col = np.clip(np.floor(col + 0.5), 0.0, self.width_px - 1.0)
        edge = np.where(bearing >= 0.0, 0.0, self.width_px - 1.0)
        # An intp array gives an intp scalar for a 0-d bearing (`_result` is typed for floats).
        return cast("np.ndarray | np.intp", _result(np.where(in_view, col, edge).astype(np.intp)))

    def bearings(self) -> np.ndarray:
        """(W,) float64 bearings [rad] of every column centre, column 0 (leftmost) first."""
        return np.asarray(self.column_bearing(np.arange(self.width_px, dtype=np.float64)))

    # Rows <-> heights and ground range --------------------------------------------------------

    def row_of(self, height_m: ArrayLike, depth_m: ArrayLike) -> np.ndarray | np.float64:
        """Row coordinate v of a point `height_m` above the optical centre at depth `depth_m`.

        `v = cy - fx*height_m/depth_m` (continuous row coordinate: pixel row r spans [r, r+1);
        negative heights are below the optical centre and appear below the horizon row `cy`).
        `depth_m = +inf` gives the horizon `cy`. Broadcasts its arguments.

        Raises:
            ValueError: if a height is not finite or a depth is not > 0 (NaN included): points
                at or behind the camera have no image.
        """
        height = _as_float64(height_m)
        depth = _as_float64(depth_m)
        bad_height = ~np.isfinite(height)
        if bad_height.any():
            raise ValueError(f"height_m must be finite, got {_first(height, bad_height)!r}")
        bad_depth = ~(depth > 0.0)
        if bad_depth.any():
            raise ValueError(f"depth_m must be > 0, got {_first(depth, bad_depth)!r}")
        # height/depth can only overflow for subnormal depths; the limit (+-inf rows) is right.
        with np.errstate(over="ignore"):
            return _result(self.cy_px - self.fx_px * (height / depth))

    def ground_range_of_row(self, row: ArrayLike, mount_height_m: float) -> np.ndarray | np.float64:
        """Forward range [m] of the ground point seen at row coordinate `row`.

        The ground plane lies `mount_height_m` below the optical centre, so a ground point at
        depth d appears at `v = cy + fx*mount_height_m/d`; inverted, `d = fx*mount_height_m /
        (v - cy)` for rows below the horizon and `+inf` for rows at or above it (`v <= cy`).
        `row` is the continuous coordinate (the centre of pixel row r is r + 0.5).

        Raises:
            ValueError: if a row is NaN or `mount_height_m` is not finite and > 0.
        """
        mount = _check_positive_scalar("mount_height_m", mount_height_m)
        row_arr = _as_float64(row)
        bad = np.isnan(row_arr)
        if bad.any():
            raise ValueError(f"row must not be NaN, got {_first(row_arr, bad)!r}")
        below_horizon = row_arr > self.cy_px
        offset = np.where(below_horizon, row_arr - self.cy_px, 1.0)
        # A row a hair below the horizon is infinitely far away: overflow to +inf is the limit.
        with np.errstate(over="ignore"):
            range_m = np.where(below_horizon, (self.fx_px * mount) / offset, np.inf)
        return _result(range_m)

    def row_of_ground_range(
        self, range_m: ArrayLike, mount_height_m: float
    ) -> np.ndarray | np.float64:
        """Row coordinate v of the ground point at forward range `range_m` [m].

        `v = cy + fx*mount_height_m/range_m`; `range_m = +inf` gives the horizon `cy`. The row
        may lie below the image (v > H) for ground points closer than the image's lowest ray.

        Raises:
            ValueError: if a range is not > 0 (NaN included) or `mount_height_m` is not finite
                and > 0.
        """
        mount = _check_positive_scalar("mount_height_m", mount_height_m)
        range_arr = _as_float64(range_m)
        bad = ~(range_arr > 0.0)
        if bad.any():
            raise ValueError(f"range_m must be > 0, got {_first(range_arr, bad)!r}")
        with np.errstate(over="ignore"):
            return _result(self.cy_px + (self.fx_px * mount) / range_arr)
