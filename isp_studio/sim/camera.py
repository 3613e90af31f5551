"""The ego camera: a numpy ray-caster that reproduces Chipmunk's shape tests, and the "2.5-D"
rendering built on it.

One ray per image column from the ego centre; the nearest hit in a column is drawn as a vertical
run of pixels from the object's ground contact up to its top edge. Objects farther away in the
same column are not drawn even where they would show above or below the nearest one (a
simplification: the pipeline reads a band around the horizon, where the nearest object is what
matters). Depth is measured along the optical axis.

`isp_studio.sim2d.World` keeps one `CameraRig` (rebuilt when the camera parameters change or an
object is added) and calls `cast_columns` and `paint_columns` once per frame.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pymunk
import pymunk.batch

from ..isp.camera import PinholeCamera
from ..isp.params import CameraParams
from .agents import Agent

#: Smallest depth drawn [m]: a ray that starts inside an obstacle (the ego pushed into it) hits
#: at distance 0, and this keeps the projection finite (the object then fills its column).
MIN_DEPTH_M = 1e-3


@dataclass(frozen=True)
class CameraRig:
    """Constants of the renderer, rebuilt only when the camera parameters change or an object
    is added."""

    params: CameraParams
    camera: PinholeCamera
    bearings_rad: np.ndarray  # (W,)
    neg_bearings_rad: np.ndarray  # (W,): -bearings_rad, ascending
    ray_length_m: np.ndarray  # (W,): ray lengths reaching a depth of max_range_m on the axis
    row_index: np.ndarray  # (H, 1) uint16: r
    offset_buffer: np.ndarray  # (H, W) uint16 scratch
    cover_buffer: np.ndarray  # (H, W) bool scratch
    shapes: ShapeTable  # the world's shapes as arrays (rebuilt when an object is added)


# ----------------------------------------------------------------------------------------------
# Ray casting in numpy.
#
# `render` casts one ray per image column against the shapes its camera filter lets
# through. pymunk's `segment_query_first` did this one column at a time (about half of a tick at
# 320x240, benchmarks/results/profile_tick_320.txt); the functions below reproduce its answers
# for all columns at once. They follow Chipmunk's own tests shape by shape (cpShapeSegmentQuery:
# a ray that starts inside a shape hits it at alpha 0; CircleSegmentQuery;
# cpSegmentShapeSegmentQuery; cpPolyShapeSegmentQuery), in coordinates relative to the ray
# origin, so the two agree up to rounding: a column can differ only where a ray grazes a shape
# or two shapes are hit at the same distance (tests/test_sim2d.py compares them).

#: Bearings are widened by this much [rad] when choosing the columns that may see a shape, so
#: that rounding never drops a column; the exact test of each (column, shape) pair decides.
_BEARING_MARGIN_RAD = 1e-9
#: Most (column, shape) pairs evaluated at once. A shape spans at most W columns, so this
#: bounds the temporaries (a few tens of MB) whatever the scene.
MAX_RAY_PAIRS = 1 << 17
#: Index of the vertex before each of a quad's four.
_PREVIOUS_VERTEX = np.array([3, 0, 1, 2])
#: Fields read from pymunk's bodies in one batch call per frame (see `agent_states`).
_BODY_FIELDS = (
    pymunk.batch.BodyFields.BODY_ID
    | pymunk.batch.BodyFields.POSITION
    | pymunk.batch.BodyFields.ANGLE
    | pymunk.batch.BodyFields.VELOCITY
)


@dataclass(frozen=True, eq=False)
class _Shapes:
    """Shapes as arrays, by pymunk type, in one frame of reference [m].

    Circles are pymunk Circles (poles, people). Capsules are pymunk Segments with a radius
    (walls). Quads are pymunk Polys with four vertices and no radius (boxes, cars), vertices in
    pymunk's order (counter-clockwise; plane i is the edge from vertex i - 1 to vertex i).
    Labels are int64 label ids.
    """

    circle_xy: np.ndarray  # (C, 2)
    circle_radius_m: np.ndarray  # (C,)
    circle_label: np.ndarray  # (C,)
    capsule_a_xy: np.ndarray  # (K, 2)
    capsule_b_xy: np.ndarray  # (K, 2)
    capsule_radius_m: np.ndarray  # (K,)
    capsule_label: np.ndarray  # (K,)
    quad_xy: np.ndarray  # (Q, 4, 2)
    quad_label: np.ndarray  # (Q,)


def _frame_shapes(
    static: _Shapes,
    origin_xy: tuple[float, float],
    *,
    people_xy: np.ndarray,
    people_radius_m: np.ndarray,
    people_label: np.ndarray,
    cars_xy: np.ndarray,
    cars_label: np.ndarray,
) -> _Shapes:
    """The static shapes and the given agents, relative to `origin_xy` (static ones first).

    Args:
        static: static shapes in world coordinates.
        origin_xy: the new origin [m].
        people_xy: (P, 2) centres of people (circles) in world coordinates; people_radius_m
            and people_label (P,).
        cars_xy: (M, 4, 2) vertices of cars (quads) in world coordinates; cars_label (M,).
    """
    origin = np.asarray(origin_xy, dtype=np.float64)
    return _Shapes(
        circle_xy=np.concatenate([static.circle_xy, people_xy]) - origin,
        circle_radius_m=np.concatenate([static.circle_radius_m, people_radius_m]),
        circle_label=np.concatenate([static.circle_label, people_label]),
        capsule_a_xy=static.capsule_a_xy - origin,
        capsule_b_xy=static.capsule_b_xy - origin,
        capsule_radius_m=static.capsule_radius_m,
        capsule_label=static.capsule_label,
        quad_xy=np.concatenate([static.quad_xy, cars_xy]) - origin,
        quad_label=np.concatenate([static.quad_label, cars_label]),
    )


def posed_quads(local_xy: np.ndarray, states: np.ndarray) -> np.ndarray:
    """(M, 4, 2) world vertices of quads given in their bodies' frames, for bodies with
    states rows (x_m, y_m, angle_rad, ...): p + R(angle)·v, as pymunk's body transform."""
    cos_a = np.cos(states[:, 2:3])
    sin_a = np.sin(states[:, 2:3])
    x, y = local_xy[..., 0], local_xy[..., 1]
    posed = np.empty_like(local_xy)
    posed[..., 0] = cos_a * x - sin_a * y + states[:, 0:1]
    posed[..., 1] = sin_a * x + cos_a * y + states[:, 1:2]
    return posed


def _shapes_of(
    circles: list[tuple[float, float, float, int]],
    capsules: list[tuple[float, float, float, float, float, int]],
    quads: list[tuple[list[tuple[float, float]], int]],
) -> _Shapes:
    """`_Shapes` from (x, y, radius, label), (ax, ay, bx, by, radius, label), (vertices, label)."""
    circle = np.asarray(circles, dtype=np.float64).reshape(-1, 4)
    capsule = np.asarray(capsules, dtype=np.float64).reshape(-1, 6)
    return _Shapes(
        circle_xy=circle[:, 0:2].copy(),
        circle_radius_m=circle[:, 2].copy(),
        circle_label=circle[:, 3].astype(np.int64),
        capsule_a_xy=capsule[:, 0:2].copy(),
        capsule_b_xy=capsule[:, 2:4].copy(),
        capsule_radius_m=capsule[:, 4].copy(),
        capsule_label=capsule[:, 5].astype(np.int64),
        quad_xy=np.asarray([v for v, _ in quads], dtype=np.float64).reshape(-1, 4, 2),
        quad_label=np.asarray([label for _, label in quads], dtype=np.int64),
    )


def _quad_vertices(shape: pymunk.Shape) -> list[tuple[float, float]]:
    """The vertices of a four-sided pymunk Poly without radius (a box), in pymunk's order.

    Raises:
        TypeError: for a shape the ray caster does not handle (not a Poly).
        ValueError: for a Poly with a radius or with other than four vertices.
    """
    if not isinstance(shape, pymunk.Poly):
        raise TypeError(f"the ray caster handles Circle, Segment and Poly, not {type(shape)!r}")
    vertices = [(float(x), float(y)) for x, y in shape.get_vertices()]
    if len(vertices) != 4 or shape.radius != 0.0:
        raise ValueError(
            f"the ray caster handles boxes: 4 vertices and radius 0, got {len(vertices)} "
            f"vertices and radius {shape.radius!r}"
        )
    return vertices


@dataclass(frozen=True, eq=False)
class ShapeTable:
    """What the ray caster needs to know about the world's shapes, rebuilt when one is added.

    Attributes:
        object_count: `len(World._heights_by_label)` when built (it grows with every object).
        static: the static shapes in world coordinates.
        sorted_body_ids: (N,) the agents' pymunk body ids, sorted; `agent_of_sorted` (N,) maps
            them back to agent indices.
        agent_label: (N,) int64. agent_extent_m: (N,) (`_Agent.extent_m`).
        agent_radius_m: (N,) radius of a person's circle (0 for a car).
        person_index: (P,) agent indices of people.
        car_index: (M,) agent indices of cars; car_local_xy: (M, 4, 2) vertices in the body frame.
        state_columns: (5,) columns of (x, y, angle, vx, vy) in a batch record.
        float_stride: floats per batch record.
        buffer: scratch buffer of the batch call (one per world, used by its thread only).
    """

    object_count: int
    static: _Shapes
    sorted_body_ids: np.ndarray
    agent_of_sorted: np.ndarray
    agent_label: np.ndarray
    agent_extent_m: np.ndarray
    agent_radius_m: np.ndarray
    person_index: np.ndarray
    car_index: np.ndarray
    car_local_xy: np.ndarray
    state_columns: np.ndarray
    float_stride: int
    buffer: pymunk.batch.Buffer


def _wrap_pi(angle_rad: np.ndarray) -> np.ndarray:
    """Angles wrapped into [-pi, pi)."""
    return np.remainder(angle_rad + math.pi, math.tau) - math.pi


def _circle_query_alpha(
    centre_x: np.ndarray,
    centre_y: np.ndarray,
    c_m2: np.ndarray,
    dx: np.ndarray,
    dy: np.ndarray,
    qa: np.ndarray,
) -> np.ndarray:
    """Chipmunk's CircleSegmentQuery per element: the first alpha in [0, 1] at which the ray
    alpha·(dx, dy) from the origin enters the circle; +inf if it does not.

    The centre is relative to the ray origin, `c_m2` = |centre|² - radius² (> 0: the origin is
    outside; `_cast_rays` handles a ray from inside) and qa = dx² + dy².
    """
    qb = -(centre_x * dx + centre_y * dy)
    det = qb * qb - qa * c_m2
    alpha = (-qb - np.sqrt(np.maximum(det, 0.0))) / qa
    return np.where((det >= 0.0) & (alpha >= 0.0) & (alpha <= 1.0), alpha, np.inf)


def _quad_planes(quad_xy: np.ndarray) -> tuple[np.ndarray, ...]:
    """Chipmunk's splitting planes of quads relative to the origin, each (Q, 4).

    Plane i runs from vertex i - 1 to vertex i with the outward unit normal n (pymunk's
    `cpvnormalize(cpvrperp(v_i - v_{i-1}))`). Returns nx, ny, d = -n·v_i (> 0: the origin is
    in front of the plane), and the edge's extent along it, cross(n, v_{i-1}) and
    cross(n, v_i).
    """
    x, y = quad_xy[..., 0], quad_xy[..., 1]
    x0, y0 = x[:, _PREVIOUS_VERTEX], y[:, _PREVIOUS_VERTEX]
    ex, ey = x - x0, y - y0
    inverse_length = 1.0 / np.hypot(ex, ey)
    nx, ny = ey * inverse_length, -ex * inverse_length
    return nx, ny, -(nx * x + ny * y), nx * y0 - ny * x0, nx * y - ny * x


def _column_spans(
    mid_rad: np.ndarray, half_width_rad: np.ndarray, neg_bearings_rad: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Columns [start, stop) whose bearings lie within mid ± half_width (plus the margin).

    `neg_bearings_rad` is minus the column bearings (ascending). `mid_rad` must be in
    [-pi, pi] and the field of view narrower than pi: then an interval narrower than pi never
    needs wrapping, and a half-width of pi/2 or more is taken as every column.
    """
    half_width_rad = half_width_rad + _BEARING_MARGIN_RAD
    start = np.searchsorted(neg_bearings_rad, -(mid_rad + half_width_rad), side="left")
    stop = np.searchsorted(neg_bearings_rad, -(mid_rad - half_width_rad), side="right")
    every = half_width_rad >= math.pi / 2
    start[every] = 0
    stop[every] = neg_bearings_rad.size
    return start, stop


def pair_blocks(start: np.ndarray, stop: np.ndarray) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """(shape index, column) pairs for shape k and every column in [start[k], stop[k]), in
    blocks of at most `MAX_RAY_PAIRS` pairs (or one shape)."""
    counts = np.maximum(stop - start, 0)
    ends = np.cumsum(counts)
    first = 0
    while first < counts.size:
        base = int(ends[first - 1]) if first else 0
        last = max(int(np.searchsorted(ends, base + MAX_RAY_PAIRS, side="right")), first + 1)
        block_counts = counts[first:last]
        total = int(ends[last - 1]) - base
        if total:
            shape = np.repeat(np.arange(first, last), block_counts)
            offsets = np.cumsum(block_counts) - block_counts
            column = np.arange(total) + np.repeat(start[first:last] - offsets, block_counts)
            yield shape, column
        first = last


class _NearestHits:
    """Per column, the smallest alpha of the hits added and its label (ties: the lowest)."""

    def __init__(self, width: int) -> None:
        self._alpha = np.full(width, np.inf)
        self._label = np.zeros(width, dtype=np.int64)
        self._pending: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._pending_count = 0

    def add(self, column: np.ndarray, alpha: np.ndarray, label: np.ndarray) -> None:
        """Record hits: alpha in [0, 1] (others are misses) per column, with their labels.

        They are reduced in batches, so memory stays within about `MAX_RAY_PAIRS` + W hits.
        """
        hit = alpha <= 1.0
        self._pending.append((column[hit], alpha[hit], label[hit]))
        self._pending_count += self._pending[-1][0].size
        if self._pending_count > MAX_RAY_PAIRS:
            self._reduce()

    def result(self) -> tuple[np.ndarray, np.ndarray]:
        """(labels (W,) int64, 0 for none; alpha (W,), +inf for none)."""
        self._reduce()
        return self._label, self._alpha

    def _reduce(self) -> None:
        known = np.flatnonzero(np.isfinite(self._alpha))
        # What is already known counts as one more hit per column.
        parts = [(known, self._alpha[known], self._label[known]), *self._pending]
        self._pending, self._pending_count = [], 0
        column, alpha, label = (np.concatenate(arrays) for arrays in zip(*parts, strict=True))
        np.minimum.at(self._alpha, column, alpha)
        winner = alpha == self._alpha[column]
        # Ties (two shapes at the same distance, such as the shared end caps of walls meeting
        # at a corner) go to the lowest label. pymunk keeps the first it finds in its
        # bounding-box tree, which was the earlier-added (lower) label wherever we compared.
        won = column[winner]
        self._label[won] = np.iinfo(np.int64).max
        np.minimum.at(self._label, won, label[winner])


#: A kind of shape prepared for casting: bearing interval (mid, half-width) and reach per
#: shape, their labels, and alpha(shape index, column) for (shape, column) pairs.
_PreparedKind = tuple[
    np.ndarray, np.ndarray, np.ndarray, np.ndarray, Callable[[np.ndarray, np.ndarray], np.ndarray]
]


def _cast_rays(
    shapes: _Shapes,
    dx: np.ndarray,
    dy: np.ndarray,
    *,
    forward_xy: tuple[float, float],
    neg_bearings_rad: np.ndarray,
    max_depth_m: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The first hit of every ray from the origin, as pymunk's `segment_query_first` reports it.

    Each shape is tested only against the columns within its bearing interval (and not at all
    beyond `max_depth_m`), so the cost grows with the columns each shape covers, not with
    columns × shapes. If the origin lies inside a shape or on its outline, every ray hits that
    shape at alpha 0 (pymunk's point query); if several do, the first in the order circles,
    capsules, quads (pymunk's pick among them depends on its bounding-box tree).

    Args:
        shapes: shapes relative to the ray origin.
        dx, dy: (W,) ray vectors (end minus origin); alpha is the fraction of this vector.
        forward_xy: unit vector of the optical axis.
        neg_bearings_rad: (W,) minus each ray's bearing from the axis, ascending; the bearings
            lie within (-pi/2, pi/2).
        max_depth_m: no ray reaches farther than this along the axis.

    Returns:
        labels: (W,) int64 label of the first hit, 0 for none. alpha: (W,) its alpha in
        [0, 1], +inf for none.
    """
    fx, fy = forward_xy
    depth_limit_m = max_depth_m * (1.0 + 1e-9)
    qa = dx * dx + dy * dy
    kinds: list[_PreparedKind] = []

    def camera_frame(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return x * fx + y * fy, fx * y - fy * x

    def everywhere(label: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.full(dx.size, label, dtype=np.int64), np.zeros(dx.size)

    if shapes.circle_label.size:
        cx, cy = shapes.circle_xy[:, 0], shapes.circle_xy[:, 1]
        circle_radius = shapes.circle_radius_m
        distance = np.hypot(cx, cy)
        inside = distance - circle_radius <= 0.0
        if inside.any():
            return everywhere(shapes.circle_label[np.argmax(inside)])
        c_m2 = cx * cx + cy * cy - circle_radius * circle_radius
        forward, left = camera_frame(cx, cy)

        def circle_alpha(shape: np.ndarray, column: np.ndarray) -> np.ndarray:
            return _circle_query_alpha(
                cx[shape], cy[shape], c_m2[shape], dx[column], dy[column], qa[column]
            )

        kinds.append(
            (
                np.arctan2(left, forward),
                np.arcsin(np.minimum(circle_radius / distance, 1.0)),
                forward - circle_radius <= depth_limit_m,
                shapes.circle_label,
                circle_alpha,
            )
        )

    if shapes.capsule_label.size:
        ax, ay = shapes.capsule_a_xy[:, 0], shapes.capsule_a_xy[:, 1]
        bx, by = shapes.capsule_b_xy[:, 0], shapes.capsule_b_xy[:, 1]
        capsule_radius = shapes.capsule_radius_m
        # The nearest point of the axis: cpClosetPointOnSegment(p, a, b) =
        # b + (a - b)·clamp01((a - b)·(p - b) / |a - b|²).
        ab_x, ab_y = ax - bx, ay - by
        t = np.clip(-(ab_x * bx + ab_y * by) / (ab_x * ab_x + ab_y * ab_y), 0.0, 1.0)
        axis_distance = np.hypot(bx + ab_x * t, by + ab_y * t)
        inside = axis_distance - capsule_radius <= 0.0
        if inside.any():
            return everywhere(shapes.capsule_label[np.argmax(inside)])
        # cpSegmentShapeSegmentQuery: the face on the origin's side, offset by the radius, is
        # hit if the ray's line passes between its ends and the ray crosses it; if the line
        # passes outside them, the nearer end cap.
        ex, ey = bx - ax, by - ay
        inverse_length = 1.0 / np.hypot(ex, ey)
        nx, ny = ey * inverse_length, -ex * inverse_length
        d = ax * nx + ay * ny
        flip = np.where(d > 0.0, -capsule_radius, capsule_radius)
        face_ax, face_ay = ax + nx * flip, ay + ny * flip
        face_bx, face_by = bx + nx * flip, by + ny * flip
        d_offset = d + flip
        c_a = ax * ax + ay * ay - capsule_radius * capsule_radius
        c_b = bx * bx + by * by - capsule_radius * capsule_radius

        def capsule_alpha(shape: np.ndarray, column: np.ndarray) -> np.ndarray:
            rdx, rdy, rqa = dx[column], dy[column], qa[column]
            between = (rdx * face_ay[shape] - rdy * face_ax[shape]) * (
                rdx * face_by[shape] - rdy * face_bx[shape]
            ) <= 0.0
            off = d_offset[shape]
            bd = rdx * nx[shape] + rdy * ny[shape] - off
            crosses = between & (-off * bd < 0.0)
            face_alpha = -off / np.where(crosses, -off - bd, 1.0)
            caps = np.minimum(
                _circle_query_alpha(ax[shape], ay[shape], c_a[shape], rdx, rdy, rqa),
                _circle_query_alpha(bx[shape], by[shape], c_b[shape], rdx, rdy, rqa),
            )
            return np.where(between, np.where(crosses, face_alpha, np.inf), caps)

        # Bearing interval: the axis's, widened by the radius seen from the nearest point.
        fa, la = camera_frame(ax, ay)
        fb, lb = camera_frame(bx, by)
        angle_a = np.arctan2(la, fa)
        sweep = _wrap_pi(np.arctan2(lb, fb) - angle_a)
        kinds.append(
            (
                _wrap_pi(angle_a + sweep / 2.0),
                np.abs(sweep) / 2.0 + np.arcsin(np.minimum(capsule_radius / axis_distance, 1.0)),
                np.minimum(fa, fb) - capsule_radius <= depth_limit_m,
                shapes.capsule_label,
                capsule_alpha,
            )
        )

    if shapes.quad_label.size:
        nx4, ny4, d4, low4, high4 = _quad_planes(shapes.quad_xy)
        # Inside (or on) a convex quad: in front of none of its planes.
        inside = ~(d4 > 0.0).any(axis=1)
        if inside.any():
            return everywhere(shapes.quad_label[np.argmax(inside)])

        def quad_alpha(shape: np.ndarray, column: np.ndarray) -> np.ndarray:
            # cpPolyShapeSegmentQuery: a plane the origin is in front of (or on) is crossed at
            # alpha = d / -(delta·n), which counts if it lies on the edge. Seen from outside a
            # convex quad, only the entry edge qualifies (two at a corner, at the same alpha),
            # so the smallest such alpha is pymunk's (which keeps the last plane's).
            rdx, rdy = dx[column][:, None], dy[column][:, None]
            pnx, pny, pd = nx4[shape], ny4[shape], d4[shape]
            denominator = -(rdx * pnx + rdy * pny)
            ok = (pd >= 0.0) & (denominator != 0.0)
            t = pd / np.where(ok, denominator, 1.0)
            along = pnx * (rdy * t) - pny * (rdx * t)
            ok &= (t >= 0.0) & (t <= 1.0) & (low4[shape] <= along) & (along <= high4[shape])
            return np.where(ok, t, np.inf).min(axis=1)

        forward, left = camera_frame(shapes.quad_xy[..., 0], shapes.quad_xy[..., 1])
        centre = np.arctan2(left.mean(axis=1), forward.mean(axis=1))
        relative = _wrap_pi(np.arctan2(left, forward) - centre[:, None])
        lowest, highest = relative.min(axis=1), relative.max(axis=1)
        kinds.append(
            (
                _wrap_pi(centre + (lowest + highest) / 2.0),
                (highest - lowest) / 2.0,
                forward.min(axis=1) <= depth_limit_m,
                shapes.quad_label,
                quad_alpha,
            )
        )

    hits = _NearestHits(dx.size)
    for mid, half, near, labels, pair_alpha in kinds:
        start, stop = _column_spans(mid, half, neg_bearings_rad)
        for shape, column in pair_blocks(start, np.where(near, stop, start)):
            hits.add(column, pair_alpha(shape, column), labels[shape])
    return hits.result()


def build_rig(camera_params: CameraParams, shapes: ShapeTable) -> CameraRig:
    """The renderer's constants for `camera_params` over the shapes of `shapes`.

    Raises:
        ValueError: if `height_px` >= 32768 (`paint_columns` paints rows with uint16 offsets).
    """
    if camera_params.height_px >= 2**15:
        # `paint_columns` paints rows with uint16 offsets that must not wrap onto a run.
        raise ValueError(f"height_px must be < 32768, got {camera_params.height_px!r}")
    camera = PinholeCamera.from_hfov(
        camera_params.width_px, camera_params.height_px, camera_params.hfov_deg
    )
    bearings_rad = np.asarray(camera.bearings(), dtype=np.float64)
    shape = (camera.height_px, camera.width_px)
    return CameraRig(
        params=camera_params,
        camera=camera,
        bearings_rad=bearings_rad,
        neg_bearings_rad=-bearings_rad,
        ray_length_m=camera_params.max_range_m / np.cos(bearings_rad),
        row_index=np.arange(camera.height_px, dtype=np.uint16)[:, None],
        offset_buffer=np.empty(shape, dtype=np.uint16),
        cover_buffer=np.empty(shape, dtype=bool),
        shapes=shapes,
    )


def shape_table(
    label_of_shape: Mapping[pymunk.Shape, int],
    agent_of_shape: Mapping[pymunk.Shape, Agent],
    agents: Sequence[Agent],
    *,
    object_count: int,
) -> ShapeTable:
    """Collect the shapes the camera sees as arrays (O(objects); the world caches it in its rig).

    Args:
        label_of_shape: every registered shape (static and agents) and its label.
        agent_of_shape: the agents' shapes (the static ones are the others).
        agents: the agents in index order.
        object_count: the world's object count now (`ShapeTable.object_count`).
    """
    circles: list[tuple[float, float, float, int]] = []
    capsules: list[tuple[float, float, float, float, float, int]] = []
    quads: list[tuple[list[tuple[float, float]], int]] = []
    for shape, label in label_of_shape.items():
        if shape in agent_of_shape:
            continue
        # Static shapes sit on the static body (identity transform): local = world.
        if isinstance(shape, pymunk.Circle):
            circles.append((*shape.offset, shape.radius, label))
        elif isinstance(shape, pymunk.Segment):
            if shape.a == shape.b:
                # A zero-length Segment has no faces: pymunk sees only its caps.
                circles.append((*shape.a, shape.radius, label))
            else:
                capsules.append((*shape.a, *shape.b, shape.radius, label))
        else:
            quads.append((_quad_vertices(shape), label))
    people = [a for a in agents if a.kind == "person"]
    cars = [a for a in agents if a.kind == "car"]
    for agent in people:
        if not (isinstance(agent.shape, pymunk.Circle) and agent.shape.offset == (0.0, 0.0)):
            raise TypeError("a person must be a pymunk Circle centred on its body")
    body_ids = np.asarray([a.body.id for a in agents], dtype=np.uintp)
    order = np.argsort(body_ids, kind="stable")
    layout = pymunk.batch.get_body_layout(_BODY_FIELDS)
    position = layout[pymunk.batch.BodyFields.POSITION][0]
    angle = layout[pymunk.batch.BodyFields.ANGLE][0]
    velocity = layout[pymunk.batch.BodyFields.VELOCITY][0]
    return ShapeTable(
        object_count=object_count,
        static=_shapes_of(circles, capsules, quads),
        sorted_body_ids=body_ids[order],
        agent_of_sorted=order,
        agent_label=np.asarray([a.label for a in agents], dtype=np.int64),
        agent_extent_m=np.asarray([a.extent_m for a in agents], dtype=np.float64),
        agent_radius_m=np.asarray(
            [a.shape.radius if a.kind == "person" else 0.0 for a in agents], dtype=np.float64
        ),
        person_index=np.asarray([a.index for a in people], dtype=np.intp),
        car_index=np.asarray([a.index for a in cars], dtype=np.intp),
        car_local_xy=np.asarray([_quad_vertices(a.shape) for a in cars], dtype=np.float64).reshape(
            -1, 4, 2
        ),
        state_columns=np.asarray(
            [position, position + 1, angle, velocity, velocity + 1], dtype=np.intp
        ),
        float_stride=layout.float_stride,
        buffer=pymunk.batch.Buffer(),
    )


def agent_states(space: pymunk.Space, table: ShapeTable) -> np.ndarray:
    """(N, 5) float64 rows (x_m, y_m, angle_rad, vx_mps, vy_mps) of the agents, in agent order.

    One `pymunk.batch` call copies every body's record (a few µs for 1000 bodies, where
    reading `Body.position` and `Body.velocity` costs about 1 µs each per agent); rows are
    matched to agents by body id, so the order of pymunk's body list does not matter.
    """
    count = table.agent_label.size
    if count == 0:
        return np.empty((0, 5))
    buffer = table.buffer
    buffer.clear()
    pymunk.batch.get_space_bodies(space, _BODY_FIELDS, buffer)
    ids = np.frombuffer(buffer.int_buf(), dtype=np.uintp)
    records = np.frombuffer(buffer.float_buf(), dtype=np.float64).reshape(-1, table.float_stride)
    slot = np.minimum(np.searchsorted(table.sorted_body_ids, ids), count - 1)
    match = table.sorted_body_ids[slot] == ids
    if np.count_nonzero(match) != count:
        raise RuntimeError("an agent's body is missing from the pymunk space")
    states = np.empty((count, 5))
    states[table.agent_of_sorted[slot[match]]] = records[match][:, table.state_columns]
    return states


def cast_columns(
    rig: CameraRig, states: np.ndarray, *, ego_xy: tuple[float, float], angle_rad: float
) -> tuple[np.ndarray, np.ndarray]:
    """What each column's ray hits first: labels (W,) uint16 (0: nothing) and alpha (W,),
    the hit's fraction of the ray length (+inf: nothing).

    The same answers as pymunk's `space.segment_query_first(ego, end(col), 0.0, filter)` per
    column (the camera's filter lets static shapes and agents through), computed for all
    columns at once by `_cast_rays`. Agents farther than their extent from the view wedge (or
    beyond `max_range_m`) are left out first, so the cost grows with the agents in view.

    Args:
        rig: the renderer's constants and the world's shapes.
        states: the agents' `agent_states` rows.
        ego_xy: the ray origin [m]. angle_rad: the ego's heading (the optical axis).
    """
    cam_params = rig.params
    ex, ey = ego_xy
    angles = angle_rad + rig.bearings_rad
    # The same ray ends as the per-column pymunk queries used.
    dx = (ex + rig.ray_length_m * np.cos(angles)) - ex
    dy = (ey + rig.ray_length_m * np.sin(angles)) - ey
    fx, fy = math.cos(angle_rad), math.sin(angle_rad)
    table = rig.shapes
    people = cars = np.empty(0, dtype=np.intp)
    cars_xy = np.empty((0, 4, 2))
    if states.size:
        qx, qy = states[:, 0] - ex, states[:, 1] - ey
        depth_m = qx * fx + qy * fy
        left_m = fx * qy - fy * qx
        # Within an agent's extent of the view wedge (of both half-planes bounding it) and
        # of the depth range: no other agent can be hit or contain the ego centre.
        half_fov_rad = math.radians(cam_params.hfov_deg) / 2.0
        cos_h, sin_h = math.cos(half_fov_rad), math.sin(half_fov_rad)
        extent_m = table.agent_extent_m
        keep = (
            (depth_m - extent_m <= cam_params.max_range_m * (1.0 + 1e-9))
            & (left_m * cos_h - depth_m * sin_h <= extent_m)
            & (-left_m * cos_h - depth_m * sin_h <= extent_m)
        )
        if table.person_index.size:
            people = table.person_index[keep[table.person_index]]
        if table.car_index.size:
            car_keep = keep[table.car_index]
            cars = table.car_index[car_keep]
            cars_xy = posed_quads(table.car_local_xy[car_keep], states[cars])
    shapes = _frame_shapes(
        table.static,
        (ex, ey),
        people_xy=states[people, 0:2],
        people_radius_m=table.agent_radius_m[people],
        people_label=table.agent_label[people],
        cars_xy=cars_xy,
        cars_label=table.agent_label[cars],
    )
    labels, alpha = _cast_rays(
        shapes,
        dx,
        dy,
        forward_xy=(fx, fy),
        neg_bearings_rad=rig.neg_bearings_rad,
        max_depth_m=cam_params.max_range_m,
    )
    return labels.astype(np.uint16), alpha


def paint_columns(
    rig: CameraRig, labels_col: np.ndarray, column_alpha: np.ndarray, heights_m: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Paint each column's nearest hit as a vertical run of pixels.

    With Z the hit's depth along the axis, the object covers the rows whose centres r + 0.5 lie
    in [v_top, v_bot] with v_top = cy - fx·(height_m - mount_height_m)/Z and
    v_bot = cy + fx·mount_height_m/Z.

    Args:
        rig: the renderer's constants.
        labels_col, column_alpha: `cast_columns`' answers (W,).
        heights_m: height of every label's top [m], indexed by label (0: nothing).

    Returns:
        labels: (H, W) uint16, 0 where nothing is seen.
        depth_m: (H, W) float32 depth along the optical axis, +inf where nothing is seen.
        visible: (W,) bool, the columns with at least one painted row.
        depth_col: (W,) float64 depth per column (at least `MIN_DEPTH_M`).
        span: (W, 2) [v_top, v_bot] of each visible column, clipped to [0, H]; NaN elsewhere.
    """
    cam_params = rig.params
    camera = rig.camera
    height = camera.height_px
    hit_mask = labels_col > 0
    # Depth along the axis: hit distance·cos(bearing) = alpha·ray_length·cos = alpha·range.
    depth_col = np.maximum(column_alpha * cam_params.max_range_m, MIN_DEPTH_M)
    heights = heights_m[labels_col]
    mount_m = cam_params.mount_height_m
    # Columns without a hit get an empty run (top below bottom).
    v_top = np.where(
        hit_mask, camera.cy_px - camera.fx_px * (heights - mount_m) / depth_col, np.inf
    )
    v_bot = np.where(hit_mask, camera.cy_px + camera.fx_px * mount_m / depth_col, -np.inf)
    # A column covers the rows r with r + 0.5 in [v_top, v_bot], i.e. r from
    # ceil(v_top - 0.5) to floor(v_bot - 0.5) (v - 0.5 is exact at these magnitudes, and
    # a negative v_top is clipped to row 0 anyway). Visible columns: at least one such row.
    first_row = np.maximum(np.ceil(v_top - 0.5), 0.0)
    last_row = np.minimum(np.floor(v_bot - 0.5), height - 1.0)
    visible = first_row <= last_row  # False without a hit (v_top = +inf)
    # covered[r, c] = (r - first[c]) mod 2**16 <= last[c] - first[c]: rows above the run
    # wrap around to large offsets (H <= 1080 < 2**15). A column without a run starts
    # below the image. One subtraction and one comparison instead of comparing float rows
    # twice and masking copies: painting was 4x slower that way (about 1.6 ms at 640x480).
    first16 = np.where(visible, first_row, height).astype(np.uint16)
    span16 = np.where(visible, last_row - first_row, 0.0).astype(np.uint16)
    np.subtract(rig.row_index, first16, out=rig.offset_buffer)
    covered = np.less_equal(rig.offset_buffer, span16, out=rig.cover_buffer)
    labels = np.multiply(covered, labels_col)
    depth = np.where(covered, depth_col.astype(np.float32), np.float32(np.inf))
    span = np.stack([np.clip(v_top, 0.0, height), np.clip(v_bot, 0.0, height)], axis=1)
    span[~visible] = np.nan
    return labels, depth, visible, depth_col, span
