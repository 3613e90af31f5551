"""The 2-D world: a pymunk space with the ego vehicle, obstacles, scripted agents and a camera.

Conventions (docs/conventions.md): metres, seconds, radians. The world frame has x forward at
the start, y to the left and headings counter-clockwise; bearings are positive to the left.
Every world starts with the ego at the origin, heading 0 (along +x), at rest (unless
`World.empty` is asked for another speed).

One tick is `World.step(steer_rad, accel)` (advances the fixed `DT_S` in `SUBSTEPS` pymunk
sub-steps) followed by `World.frame()` (renders the camera and fills the guidance). Everything
random comes from one `numpy.random.Generator(PCG64(seed))` per world, and pymunk is
deterministic for one sequence of operations, so one seed and one command sequence give
bit-identical snapshots and frames.

The ego is a unicycle. Its speed and yaw rate are integrated here and imposed on a dynamic
pymunk body (infinite moment) before every sub-step; the pose is read back after the sub-steps
so that contacts can push the ego. Contacts do not change the unicycle's speed.

Agents are dynamic bodies (people: circles, cars: boxes, both with infinite moment). Their
velocity is set by their script only when the script changes it (a start time, a wandering
heading change, a step of a lead car's braking or acceleration ramp, yielding to the ego): a
constant velocity costs nothing per step, and a tick does no Python work per agent. Scheduled
changes sit in a heap keyed by step index. Agents are "polite" (the report's Problem 1 assumes
that others avoid causing a collision): a moving agent whose forward corridor holds the ego
within its stopping distance + `POLITE_MARGIN_M` brakes to a stop and resumes once the ego has
left the corridor. Candidates come from a bounding-box query around the ego, never from a loop
over all agents. A "lead" car (the `follow` scenario) is the exception: it drives ahead of the
ego on its own `LeadProfile` and never yields.

The camera is "2.5-D": one ray per image column from the ego centre; the nearest hit in a column
is drawn as a vertical run of pixels from the object's ground contact up to its top edge. Objects
farther away in the same column are not drawn even where they would show above or below the
nearest one (a simplification: the pipeline reads a band around the horizon, where the nearest
object is what matters). Depth is measured along the optical axis.

Threading: a `World` and its pymunk objects belong to one thread (the sim thread). Other threads
read `World.snapshot()` (frozen, read-only arrays) and never touch the world.
"""

from __future__ import annotations

import heapq
import math
import types
from collections import deque
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from typing import Literal

import numpy as np
import pymunk
import pymunk.batch

from .isp.camera import PinholeCamera
from .isp.frame import Frame
from .isp.params import CameraParams, Params

__all__ = [
    "DT_S",
    "GOAL_RADIUS_M",
    "MAX_AGENTS",
    "SCENARIOS",
    "SUBSTEPS",
    "AgentKind",
    "AgentScript",
    "LeadProfile",
    "ObjectInfo",
    "ObjectKind",
    "Perturbation",
    "UnknownScenarioError",
    "World",
    "WorldSnapshot",
    "make_world",
]

# ----------------------------------------------------------------------------------------------
# Time and bookkeeping.

#: Control and camera period [s]: the 30 Hz the studio streams at.
DT_S = 1.0 / 30.0
#: pymunk sub-steps per `DT_S`. At the 40 m/s speed limit of VehicleParams the ego moves 0.33 m
#: per sub-step, less than its smallest radius (0.1 m) plus pymunk's 0.1 m collision slop plus a
#: 0.2 m wall; at the default 6 m/s it moves 5 cm.
SUBSTEPS = 4
#: Points kept in the ego's trail for display: about 67 s at 30 Hz, bounded memory.
TRAIL_MAX_POINTS = 2000
#: Radius of every scenario's goal disc [m].
GOAL_RADIUS_M = 2.0
#: Largest `agents` accepted by `make_world` (the crowd scenario's design point).
MAX_AGENTS = 1000
#: Crowd agents when `agents` is None.
DEFAULT_CROWD_AGENTS = 50
#: Crossing agents when `agents` is None (the brief asks for 4-6).
DEFAULT_CROSSING_AGENTS = 5
#: Look-ahead of `true_ttc_s` [s]: contacts later than this count as "not approaching". Any
#: regression threshold is far below it, and it bounds the agents considered to a region whose
#: size does not grow with the number of agents.
TTC_HORIZON_S = 10.0
#: `clearance_m` looks this far for obstacles [m]; beyond it the clearance is +inf.
CLEARANCE_RANGE_M = 100.0
#: Smallest depth drawn [m]: a ray that starts inside an obstacle (the ego pushed into it) hits
#: at distance 0, and this keeps the projection finite (the object then fills its column).
MIN_DEPTH_M = 1e-3
#: Closing speeds below this [m/s] count as "not approaching" (τ = +inf) rather than a huge τ
#: from rounding noise.
MIN_CLOSING_MPS = 1e-9
#: Time budget of the crowd scenario assumes this cruise speed [m/s] (the default of
#: VehicleParams), so a preset's tuned cruise speed does not change the scenario itself.
NOMINAL_CRUISE_MPS = 4.0
#: The guidance's wanted speed with the goal behind, as a fraction of the cruise speed (see
#: `World.guidance`).
AWAY_SPEED_FRAC = 0.25

# ----------------------------------------------------------------------------------------------
# Bodies.

#: Mass of the ego [kg]. Its velocity is imposed every sub-step, so the mass only decides how
#: contacts share the push between the ego and an agent.
EGO_MASS_KG = 300.0
PERSON_RADIUS_M = 0.35
PERSON_HEIGHT_M = 1.7
PERSON_MASS_KG = 80.0
CAR_LENGTH_M = 4.0
CAR_WIDTH_M = 1.8
CAR_HEIGHT_M = 1.5
CAR_MASS_KG = 1500.0
#: Default wall thickness [m] (a pymunk segment of radius thickness / 2).
WALL_THICKNESS_M = 0.2
WALL_HEIGHT_M = 2.0
POLE_RADIUS_M = 0.3
POLE_HEIGHT_M = 2.0
BOX_HEIGHT_M = 1.5
#: Agents and static shapes bounce elastically off each other (e = 1·1) so wandering people
#: keep their speed at walls and in the crowd; the ego has e = 0, so its contacts are plastic.
AGENT_ELASTICITY = 1.0
STATIC_ELASTICITY = 1.0
EGO_ELASTICITY = 0.0
#: No friction anywhere: the ego slides along a wall instead of sticking to it.
FRICTION = 0.0

# ----------------------------------------------------------------------------------------------
# Agent behaviour.

#: Braking and re-acceleration of a yielding agent [m/s²]; the stopping distance is
#: v² / (2·AGENT_DECEL_MPS2).
AGENT_DECEL_MPS2 = 2.0
AGENT_ACCEL_MPS2 = 1.0
#: Extra corridor length beyond the stopping distance (the report's polite agents) [m].
POLITE_MARGIN_M = 1.0
#: Extra corridor half-width beside the agent's body and the ego's radius [m].
POLITE_LATERAL_MARGIN_M = 0.25
#: A yielding agent resumes only once the ego is this much farther than the corridor [m], so it
#: does not stutter at the corridor's edge.
POLITE_RESUME_MARGIN_M = 1.0
#: Elastic contacts can speed a light agent up; `true_ttc_s` allows for agents this many times
#: faster than their script says when it bounds the region it searches.
AGENT_SPEED_BOUND_FACTOR = 2.0
#: Wandering: mean time between heading changes [s] (exponential) and their spread [rad].
WANDER_MEAN_INTERVAL_S = 3.0
WANDER_TURN_STD_RAD = 0.8
#: Wandering people walk at a speed drawn uniformly from this range [m/s].
WANDER_SPEED_RANGE_MPS = (0.6, 1.4)

# ----------------------------------------------------------------------------------------------
# Collision categories (ShapeFilter bits) and collision types.

_EGO_CATEGORY = 0b001
_STATIC_CATEGORY = 0b010
_AGENT_CATEGORY = 0b100
_CT_EGO = 1
_CT_STATIC = 2
_CT_AGENT = 3

SCENARIOS: tuple[str, ...] = (
    "open_road",
    "head_on",
    "crossing",
    "slalom",
    "crowd",
    "cul_de_sac",
    "follow",
)

ObjectKind = Literal["wall", "box", "pole", "person", "car"]
AgentKind = Literal["person", "car"]
#: "constant": constant velocity along `heading_rad`. "crossing": constant velocity
#: perpendicular to the ego's route, toward it. "head_on": constant velocity toward the ego's
#: position at creation. "wander": random heading changes at random times. "lead": along
#: `heading_rad` with the speed of its `LeadProfile` over time (never yields to the ego). Each
#: starts at `start_s` (standing still before).
AgentScript = Literal["constant", "crossing", "head_on", "wander", "lead"]

_AGENT_SCRIPTS = ("constant", "crossing", "head_on", "wander", "lead")
_AGENT_KINDS = ("person", "car")
_MAX_LABEL = np.iinfo(np.uint16).max


class UnknownScenarioError(ValueError):
    """`make_world` was given a scenario name that does not exist."""

    def __init__(self, scenario: str) -> None:
        super().__init__(f"unknown scenario {scenario!r}; valid scenarios: {', '.join(SCENARIOS)}")
        self.scenario = scenario


@dataclass(frozen=True)
class ObjectInfo:
    """What a label id stands for.

    Attributes:
        label_id: the uint16 id (>= 1) in label images.
        kind: wall, box, pole (static) or person, car (agents).
        height_m: height of the object's top above the ground.
        script: the agent's script; None for static objects.
    """

    label_id: int
    kind: ObjectKind
    height_m: float
    script: AgentScript | None = None


@dataclass(frozen=True, eq=False)
class WorldSnapshot:
    """Everything the UI draws, copied out of the world (read-only arrays, no pymunk objects).

    Boxes include car agents and circles include people (their current poses); `*_is_agent`
    tells them apart. Array lengths: B boxes, K walls, C circles, N trail points.

    Attributes:
        t_s: simulation time.
        ego_pose: (x_m, y_m, heading_rad), heading wrapped to (-pi, pi].
        ego_radius_m: the ego's collision radius.
        speed_mps: the ego's forward speed.
        trail_xy: (N, 2) past ego positions, oldest first.
        goal: (x_m, y_m, radius_m).
        collisions: contacts with the ego so far.
        reached_goal: whether the ego has reached the goal.
        done: reached the goal or ran out of time.
        box_centers_xy: (B, 2). box_sizes_m: (B, 2) (length along the box's angle, width).
        box_angles_rad: (B,). box_heights_m: (B,). box_labels: (B,) uint16.
        box_is_agent: (B,) bool.
        wall_endpoints_xy: (K, 2, 2) the two end points. wall_thickness_m: (K,).
        wall_heights_m: (K,). wall_labels: (K,) uint16.
        circle_centers_xy: (C, 2). circle_radii_m: (C,). circle_heights_m: (C,).
        circle_labels: (C,) uint16. circle_is_agent: (C,) bool.
    """

    t_s: float
    ego_pose: tuple[float, float, float]
    ego_radius_m: float
    speed_mps: float
    trail_xy: np.ndarray
    goal: tuple[float, float, float]
    collisions: int
    reached_goal: bool
    done: bool
    box_centers_xy: np.ndarray
    box_sizes_m: np.ndarray
    box_angles_rad: np.ndarray
    box_heights_m: np.ndarray
    box_labels: np.ndarray
    box_is_agent: np.ndarray
    wall_endpoints_xy: np.ndarray
    wall_thickness_m: np.ndarray
    wall_heights_m: np.ndarray
    wall_labels: np.ndarray
    circle_centers_xy: np.ndarray
    circle_radii_m: np.ndarray
    circle_heights_m: np.ndarray
    circle_labels: np.ndarray
    circle_is_agent: np.ndarray


@dataclass(frozen=True)
class LeadProfile:
    """Speed over simulation time of a "lead" agent, a car that brakes hard, stands, drives away.

    With v0 the agent's `speed_mps`, its speed at simulation time t is piecewise:

    - v0 for t < brake_at_s (cruise);
    - v0 - brake_mps2·(t - brake_at_s) until it reaches 0 at stop_at_s = brake_at_s +
      v0 / brake_mps2 (brake);
    - 0 until go_at_s = stop_at_s + stand_s (stand);
    - min(top_speed_mps, accel_mps2·(t - go_at_s)) from then on (accelerate, then keep the top
      speed for ever).

    The times are simulation times (`World.t_s`), not times since the agent's start; before its
    `start_s` the agent stands still like every agent.

    Attributes:
        brake_at_s: when the braking starts [s], finite and >= 0.
        brake_mps2: braking deceleration [m/s²], finite and > 0.
        stand_s: how long it stands still after stopping [s], finite and >= 0.
        accel_mps2: acceleration when it drives away [m/s²], finite and > 0.
        top_speed_mps: the speed it accelerates to and keeps [m/s], finite and >= 0.

    Raises:
        ValueError: on construction, if a field breaks its rule above.
    """

    brake_at_s: float
    brake_mps2: float
    stand_s: float
    accel_mps2: float
    top_speed_mps: float

    def __post_init__(self) -> None:
        for name, positive in (
            ("brake_at_s", False),
            ("brake_mps2", True),
            ("stand_s", False),
            ("accel_mps2", True),
            ("top_speed_mps", False),
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and (value > 0.0 if positive else value >= 0.0)):
                rule = "> 0" if positive else ">= 0"
                raise ValueError(f"{name} must be finite and {rule}, got {value!r}")

    def _go_at_s(self, cruise_mps: float) -> float:
        return self.brake_at_s + cruise_mps / self.brake_mps2 + self.stand_s

    def speed_mps(self, t_s: float, cruise_mps: float) -> float:
        """The profile's speed [m/s] at simulation time `t_s` for a cruise speed v0 = `cruise_mps`
        (>= 0), per the class docstring; always in [0, max(v0, top_speed_mps)]."""
        if t_s < self.brake_at_s:
            return cruise_mps
        braking_mps = cruise_mps - self.brake_mps2 * (t_s - self.brake_at_s)
        if braking_mps > 0.0:
            return braking_mps
        go_at_s = self._go_at_s(cruise_mps)
        if t_s < go_at_s:
            return 0.0
        return min(self.top_speed_mps, self.accel_mps2 * (t_s - go_at_s))

    def next_change_s(self, t_s: float, cruise_mps: float) -> float:
        """When the speed next differs from `speed_mps(t_s, cruise_mps)` [s].

        Returns:
            `t_s` itself inside a ramp (braking or accelerating: the speed changes
            continuously), the start of the next ramp during the cruise or the stand, and +inf
            once the top speed has been reached.
        """
        if t_s < self.brake_at_s:
            return self.brake_at_s
        if cruise_mps - self.brake_mps2 * (t_s - self.brake_at_s) > 0.0:
            return t_s
        go_at_s = self._go_at_s(cruise_mps)
        if t_s < go_at_s:
            return go_at_s
        if self.accel_mps2 * (t_s - go_at_s) < self.top_speed_mps:
            return t_s
        return math.inf


class _Agent:
    """Mutable state of one scripted agent (owned by its World)."""

    __slots__ = (
        "body",
        "extent_m",
        "half_length_m",
        "half_width_m",
        "heading_rad",
        "index",
        "kind",
        "label",
        "profile",
        "script",
        "shape",
        "speed_mps",
        "started",
    )

    def __init__(
        self,
        *,
        index: int,
        label: int,
        kind: AgentKind,
        script: AgentScript,
        body: pymunk.Body,
        shape: pymunk.Shape,
        speed_mps: float,
        heading_rad: float,
        half_length_m: float,
        half_width_m: float,
        profile: LeadProfile | None = None,
    ) -> None:
        self.index = index
        self.label = label
        self.kind = kind
        self.script = script
        self.body = body
        self.shape = shape
        self.speed_mps = speed_mps
        self.heading_rad = heading_rad
        self.half_length_m = half_length_m
        self.half_width_m = half_width_m
        # The speed profile of a "lead" agent (None for every other script).
        self.profile = profile
        # Largest distance from the centre to the body's outline.
        self.extent_m = math.hypot(half_length_m, half_width_m) if kind == "car" else half_width_m
        self.started = False


@dataclass(frozen=True)
class _CameraRig:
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
    shapes: _ShapeTable  # the world's shapes as arrays (rebuilt when an object is added)


def _wrap_angle(angle_rad: float) -> float:
    """`angle_rad` wrapped into (-pi, pi]."""
    wrapped = math.remainder(angle_rad, math.tau)
    return math.pi if wrapped == -math.pi else wrapped


def _circle_contact_time_s(
    rel_xy: np.ndarray, rel_vel: np.ndarray, radius_sum_m: np.ndarray
) -> np.ndarray:
    """Earliest t >= 0 with |rel_xy + rel_vel·t| <= radius_sum_m, per row; +inf if never.

    `rel_xy` and `rel_vel` are (N, 2) (obstacle minus ego); overlapping pairs give 0.
    """
    c = np.einsum("ij,ij->i", rel_xy, rel_xy) - radius_sum_m**2
    b = np.einsum("ij,ij->i", rel_xy, rel_vel)
    a = np.einsum("ij,ij->i", rel_vel, rel_vel)
    disc = b * b - a * c
    hits = (b < 0.0) & (disc >= 0.0) & (a > 0.0)
    t = (-b - np.sqrt(np.maximum(disc, 0.0))) / np.where(a > 0.0, a, 1.0)
    out = np.where(hits, np.maximum(t, 0.0), np.inf)
    return np.where(c <= 0.0, 0.0, out)


def _readonly(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


# ----------------------------------------------------------------------------------------------
# Ray casting in numpy.
#
# `World.render` casts one ray per image column against the shapes its camera filter lets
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
_MAX_RAY_PAIRS = 1 << 17
#: Index of the vertex before each of a quad's four.
_PREVIOUS_VERTEX = np.array([3, 0, 1, 2])
#: Fields read from pymunk's bodies in one batch call per frame (see `World._agent_states`).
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


def _posed_quads(local_xy: np.ndarray, states: np.ndarray) -> np.ndarray:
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
class _ShapeTable:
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


def _pair_blocks(start: np.ndarray, stop: np.ndarray) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """(shape index, column) pairs for shape k and every column in [start[k], stop[k]), in
    blocks of at most `_MAX_RAY_PAIRS` pairs (or one shape)."""
    counts = np.maximum(stop - start, 0)
    ends = np.cumsum(counts)
    first = 0
    while first < counts.size:
        base = int(ends[first - 1]) if first else 0
        last = max(int(np.searchsorted(ends, base + _MAX_RAY_PAIRS, side="right")), first + 1)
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

        They are reduced in batches, so memory stays within about `_MAX_RAY_PAIRS` + W hits.
        """
        hit = alpha <= 1.0
        self._pending.append((column[hit], alpha[hit], label[hit]))
        self._pending_count += self._pending[-1][0].size
        if self._pending_count > _MAX_RAY_PAIRS:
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
        for shape, column in _pair_blocks(start, np.where(near, stop, start)):
            hits.add(column, pair_alpha(shape, column), labels[shape])
    return hits.result()


@dataclass(frozen=True)
class Perturbation:
    """A small change to a built world's initial state: same scenario, slightly other start.

    `isp-studio check --perturb K` replays a regression entry under K of these (each at most
    1 mm, 0.05° and 1 ms), so an expectation that holds only for one trajectory bit for bit
    fails there rather than on another CPU. `World.apply_perturbation` applies one.

    Attributes:
        dx_m: added to the ego's initial x [m] (world frame).
        dy_m: added to the ego's initial y [m] (world frame).
        dheading_rad: added to the ego's initial heading [rad].
        start_delay_s: every agent runs this much later [s] (negative: earlier). Agent events
            sit on the `DT_S` step grid, so the delay is applied as its equivalent phase: each
            agent starts from its position moved back along its scripted velocity by
            speed·start_delay_s. An agent with speed 0 is left where it is.
    """

    dx_m: float = 0.0
    dy_m: float = 0.0
    dheading_rad: float = 0.0
    start_delay_s: float = 0.0


class World:
    """A pymunk world with the ego vehicle, obstacles, agents, a goal and a time limit.

    Build one with `make_world(scenario, ...)` or `World.empty(params, seed)` plus `add_*`.
    """

    def __init__(
        self,
        params: Params,
        *,
        seed: int,
        scenario: str = "empty",
        goal_xy: tuple[float, float] = (60.0, 0.0),
        time_limit_s: float = 60.0,
        ego_speed_mps: float = 0.0,
    ) -> None:
        """An empty world (no obstacles) with the ego at the origin, heading along +x.

        Args:
            params: parameter snapshot; its vehicle and camera sections are used.
            seed: seed of the world's one random generator.
            scenario: name reported by `scenario` (`make_world` passes the scenario's).
            goal_xy: centre of the goal disc (radius `GOAL_RADIUS_M`).
            time_limit_s: the run is done at this simulation time.
            ego_speed_mps: initial forward speed (clipped to the vehicle's limits at the first
                step).

        Raises:
            ValueError: if the time limit or speed is not finite and >= 0 (limit > 0).
        """
        if not (math.isfinite(time_limit_s) and time_limit_s > 0.0):
            raise ValueError(f"time_limit_s must be finite and > 0, got {time_limit_s!r}")
        if not (math.isfinite(ego_speed_mps) and ego_speed_mps >= 0.0):
            raise ValueError(f"ego_speed_mps must be finite and >= 0, got {ego_speed_mps!r}")
        self._params = params
        self._seed = seed
        self._rng = np.random.Generator(np.random.PCG64(seed))
        self._scenario = scenario
        self._goal_xy = (float(goal_xy[0]), float(goal_xy[1]))
        self._time_limit_s = float(time_limit_s)
        # Integer step counts keep t exact and `done` free of float drift.
        self._limit_steps = math.ceil(self._time_limit_s / DT_S - 1e-9)
        self._step_count = 0

        self._space = pymunk.Space()
        self._space.gravity = (0.0, 0.0)
        for other_type in (_CT_STATIC, _CT_AGENT):
            self._space.on_collision(
                _CT_EGO, other_type, begin=self._on_ego_contact, separate=self._on_ego_separate
            )
        self._camera_filter = pymunk.ShapeFilter(mask=_STATIC_CATEGORY | _AGENT_CATEGORY)
        self._static_filter = pymunk.ShapeFilter(mask=_STATIC_CATEGORY)
        self._agent_filter = pymunk.ShapeFilter(mask=_AGENT_CATEGORY)

        radius_m = params.vehicle.radius_m
        self._ego_body = pymunk.Body(EGO_MASS_KG, math.inf)
        self._ego_shape = pymunk.Circle(self._ego_body, radius_m)
        self._ego_shape.filter = pymunk.ShapeFilter(categories=_EGO_CATEGORY)
        self._ego_shape.collision_type = _CT_EGO
        self._ego_shape.elasticity = EGO_ELASTICITY
        self._ego_shape.friction = FRICTION
        self._ego_body.velocity_func = self._impose_unicycle
        self._space.add(self._ego_body, self._ego_shape)
        self._ego_radius_m = radius_m
        self._x_m = 0.0
        self._y_m = 0.0
        self._angle_rad = 0.0  # unwrapped body angle
        self._speed_mps = float(ego_speed_mps)
        self._yaw_rate_radps = 0.0
        self._trail: deque[tuple[float, float]] = deque([(0.0, 0.0)], maxlen=TRAIL_MAX_POINTS)
        self._path_length_m = 0.0

        self._collisions = 0
        # Contacts of the ego in progress (begin minus separate).
        self._ego_contacts = 0
        self._collided_labels: set[int] = set()
        self._reached_goal = False

        # Label registry: label -> info, shape -> label, label -> height (indexed array).
        self._objects: dict[int, ObjectInfo] = {}
        self._label_of_shape: dict[pymunk.Shape, int] = {}
        self._heights_by_label: list[float] = [0.0]
        self._heights_array: np.ndarray | None = None
        self._agents: list[_Agent] = []
        self._agent_of_label: dict[int, _Agent] = {}
        self._agent_of_shape: dict[pymunk.Shape, _Agent] = {}
        # (step index, agent index): the next scheduled change of each agent's velocity.
        self._events: list[tuple[int, int]] = []
        # agent index -> current speed, for agents braking for (or recovering from) the ego.
        self._yielding: dict[int, float] = {}
        # The largest distance from an agent's centre to a point of its polite corridor (without
        # the ego radius), and the largest scripted agent speed and extent.
        self._polite_reach_m = 0.0
        self._max_agent_speed_mps = 0.0
        self._max_agent_extent_m = 0.0
        self._static_boxes: list[tuple[int, float, float, float, float, float, float]] = []
        self._static_walls: list[tuple[int, float, float, float, float, float, float]] = []
        self._static_poles: list[tuple[int, float, float, float, float]] = []
        self._static_cache: dict[str, np.ndarray] | None = None
        self._rig: _CameraRig | None = None
        self._check_goal()

    @classmethod
    def empty(
        cls,
        params: Params,
        seed: int = 0,
        *,
        goal_xy: tuple[float, float] = (60.0, 0.0),
        time_limit_s: float = 60.0,
        ego_speed_mps: float = 0.0,
    ) -> World:
        """A world without obstacles, for tests and tools; add obstacles with `add_*`."""
        return cls(
            params,
            seed=seed,
            goal_xy=goal_xy,
            time_limit_s=time_limit_s,
            ego_speed_mps=ego_speed_mps,
        )

    # ------------------------------------------------------------------------------------------
    # Read-only state.

    @property
    def params(self) -> Params:
        """The parameter snapshot in use."""
        return self._params

    @property
    def scenario(self) -> str:
        return self._scenario

    @property
    def seed(self) -> int:
        return self._seed

    @property
    def rng(self) -> np.random.Generator:
        """The world's one random generator (scenario builders draw from it)."""
        return self._rng

    @property
    def t_s(self) -> float:
        """Simulation time: steps taken times `DT_S`."""
        return self._step_count * DT_S

    @property
    def step_count(self) -> int:
        return self._step_count

    @property
    def ego_xy(self) -> tuple[float, float]:
        return (self._x_m, self._y_m)

    @property
    def heading_rad(self) -> float:
        """The ego's heading, wrapped to (-pi, pi]."""
        return _wrap_angle(self._angle_rad)

    @property
    def speed_mps(self) -> float:
        """The ego's forward speed (the unicycle's; contacts do not change it)."""
        return self._speed_mps

    @property
    def yaw_rate_radps(self) -> float:
        """The yaw rate applied during the last step."""
        return self._yaw_rate_radps

    @property
    def ego_radius_m(self) -> float:
        return self._ego_radius_m

    @property
    def goal_xy(self) -> tuple[float, float]:
        return self._goal_xy

    @property
    def goal_radius_m(self) -> float:
        return GOAL_RADIUS_M

    @property
    def time_limit_s(self) -> float:
        return self._time_limit_s

    @property
    def collisions(self) -> int:
        """Number of contacts with the ego that began (one per contact, however long)."""
        return self._collisions

    @property
    def collided_labels(self) -> frozenset[int]:
        """Labels of every object the ego has touched."""
        return frozenset(self._collided_labels)

    @property
    def reached_goal(self) -> bool:
        """Whether the ego centre has been within the goal radius (stays True once reached)."""
        return self._reached_goal

    @property
    def done(self) -> bool:
        """Reached the goal or ran out of time."""
        return self._reached_goal or self._step_count >= self._limit_steps

    @property
    def path_length_m(self) -> float:
        """Distance the ego centre has travelled."""
        return self._path_length_m

    @property
    def agent_count(self) -> int:
        return len(self._agents)

    @property
    def objects(self) -> Mapping[int, ObjectInfo]:
        """Every obstacle and agent by label id (read-only view)."""
        return types.MappingProxyType(self._objects)

    def distance_to_goal_m(self) -> float:
        """Distance from the ego centre to the goal centre."""
        return math.hypot(self._goal_xy[0] - self._x_m, self._goal_xy[1] - self._y_m)

    # ------------------------------------------------------------------------------------------
    # Parameters.

    def set_params(self, params: Params) -> None:
        """Use `params` from the next step / frame on (the studio swaps them live).

        A new vehicle radius resizes the ego's circle; a new camera size or field of view
        rebuilds the renderer's constants at the next frame.
        """
        self._params = params
        radius_m = params.vehicle.radius_m
        if radius_m != self._ego_radius_m:
            self._ego_shape.unsafe_set_radius(radius_m)
            self._ego_radius_m = radius_m

    def apply_perturbation(self, perturbation: Perturbation) -> None:
        """Shift the ego's initial pose and every agent's phase (see `Perturbation`).

        Draws nothing from the world's generator, so everything the scenario draws later
        (wandering turns) is drawn as without the perturbation.

        Raises:
            ValueError: if a field is not finite, or the world has already stepped.
        """
        values = (
            perturbation.dx_m,
            perturbation.dy_m,
            perturbation.dheading_rad,
            perturbation.start_delay_s,
        )
        if not all(math.isfinite(value) for value in values):
            raise ValueError(f"perturbation must be finite, got {perturbation!r}")
        if self._step_count:
            raise ValueError("a perturbation applies to the initial state, before the first step")
        body = self._ego_body
        self._x_m += float(perturbation.dx_m)
        self._y_m += float(perturbation.dy_m)
        self._angle_rad += float(perturbation.dheading_rad)
        body.position = (self._x_m, self._y_m)
        body.angle = self._angle_rad
        self._space.reindex_shapes_for_body(body)
        self._trail.clear()
        self._trail.append((self._x_m, self._y_m))
        for agent in self._agents:
            back_m = agent.speed_mps * float(perturbation.start_delay_s)
            if back_m == 0.0:
                continue
            ax, ay = agent.body.position
            agent.body.position = (
                ax - back_m * math.cos(agent.heading_rad),
                ay - back_m * math.sin(agent.heading_rad),
            )
            self._space.reindex_shapes_for_body(agent.body)
        self._check_goal()

    # ------------------------------------------------------------------------------------------
    # Building the world.

    def _register(
        self,
        shape: pymunk.Shape,
        info_kind: ObjectKind,
        height_m: float,
        script: AgentScript | None = None,
    ) -> int:
        if not (math.isfinite(height_m) and height_m > 0.0):
            raise ValueError(f"height_m must be finite and > 0, got {height_m!r}")
        label = len(self._heights_by_label)
        if label > _MAX_LABEL:
            raise ValueError(f"too many objects: label ids are uint16 (at most {_MAX_LABEL})")
        self._objects[label] = ObjectInfo(label, info_kind, float(height_m), script)
        self._label_of_shape[shape] = label
        self._heights_by_label.append(float(height_m))
        self._heights_array = None
        self._static_cache = None
        return label

    def _add_static(self, shape: pymunk.Shape, kind: ObjectKind, height_m: float) -> int:
        shape.filter = pymunk.ShapeFilter(categories=_STATIC_CATEGORY)
        shape.collision_type = _CT_STATIC
        shape.elasticity = STATIC_ELASTICITY
        shape.friction = FRICTION
        label = self._register(shape, kind, height_m)
        self._space.add(shape)
        return label

    def add_wall(
        self,
        a_xy: tuple[float, float],
        b_xy: tuple[float, float],
        *,
        thickness_m: float = WALL_THICKNESS_M,
        height_m: float = WALL_HEIGHT_M,
    ) -> int:
        """Add a static wall from `a_xy` to `b_xy` (a segment of radius thickness/2).

        Returns:
            The wall's label id.
        """
        if not (math.isfinite(thickness_m) and thickness_m > 0.0):
            raise ValueError(f"thickness_m must be finite and > 0, got {thickness_m!r}")
        a = (float(a_xy[0]), float(a_xy[1]))
        b = (float(b_xy[0]), float(b_xy[1]))
        shape = pymunk.Segment(self._space.static_body, a, b, thickness_m / 2.0)
        label = self._add_static(shape, "wall", height_m)
        self._static_walls.append((label, *a, *b, float(thickness_m), float(height_m)))
        return label

    def add_box(
        self,
        center_xy: tuple[float, float],
        size_xy: tuple[float, float],
        *,
        angle_rad: float = 0.0,
        height_m: float = BOX_HEIGHT_M,
    ) -> int:
        """Add a static box of `size_xy` (length along `angle_rad`, width) centred at `center_xy`.

        Returns:
            The box's label id.
        """
        length_m, width_m = float(size_xy[0]), float(size_xy[1])
        if not (length_m > 0.0 and width_m > 0.0 and math.isfinite(length_m * width_m)):
            raise ValueError(f"size_xy must be finite and > 0, got {size_xy!r}")
        cx, cy = float(center_xy[0]), float(center_xy[1])
        transform = pymunk.Transform.translation(cx, cy) @ pymunk.Transform.rotation(angle_rad)
        corners = [
            (-length_m / 2, -width_m / 2),
            (length_m / 2, -width_m / 2),
            (length_m / 2, width_m / 2),
            (-length_m / 2, width_m / 2),
        ]
        shape = pymunk.Poly(self._space.static_body, corners, transform=transform)
        label = self._add_static(shape, "box", height_m)
        self._static_boxes.append(
            (label, cx, cy, length_m, width_m, float(angle_rad), float(height_m))
        )
        return label

    def add_pole(
        self,
        center_xy: tuple[float, float],
        *,
        radius_m: float = POLE_RADIUS_M,
        height_m: float = POLE_HEIGHT_M,
    ) -> int:
        """Add a static pole (a circle) at `center_xy`.

        Returns:
            The pole's label id.
        """
        if not (math.isfinite(radius_m) and radius_m > 0.0):
            raise ValueError(f"radius_m must be finite and > 0, got {radius_m!r}")
        c = (float(center_xy[0]), float(center_xy[1]))
        shape = pymunk.Circle(self._space.static_body, radius_m, offset=c)
        label = self._add_static(shape, "pole", height_m)
        self._static_poles.append((label, *c, float(radius_m), float(height_m)))
        return label

    def add_agent(
        self,
        center_xy: tuple[float, float],
        *,
        kind: AgentKind,
        script: AgentScript,
        speed_mps: float,
        heading_rad: float | None = None,
        start_s: float = 0.0,
        height_m: float | None = None,
        profile: LeadProfile | None = None,
    ) -> int:
        """Add a moving agent: a person (circle) or a car (box, length along its heading).

        The heading comes from the script: "constant" and "lead" need `heading_rad`; "wander"
        uses it as the initial heading or draws one from the world's generator; "head_on" drives
        toward the ego's current position; "crossing" drives perpendicular to the ego's current
        heading, toward the line the ego is on. The agent stands still until `start_s`. A "lead"
        agent then drives at `profile.speed_mps(t_s, speed_mps)` (its velocity is re-set at
        every step of a ramp and at each ramp's start) and never yields to the ego.

        Returns:
            The agent's label id.

        Raises:
            ValueError: for an unknown kind or script, a non-finite or negative speed or start
                time, a missing heading for "constant" or "lead", or a `profile` missing for
                "lead" or given for another script.
        """
        if kind not in _AGENT_KINDS:
            raise ValueError(f"kind must be one of {', '.join(_AGENT_KINDS)}, got {kind!r}")
        if script not in _AGENT_SCRIPTS:
            raise ValueError(f"script must be one of {', '.join(_AGENT_SCRIPTS)}, got {script!r}")
        if not (math.isfinite(speed_mps) and speed_mps >= 0.0):
            raise ValueError(f"speed_mps must be finite and >= 0, got {speed_mps!r}")
        if not (math.isfinite(start_s) and start_s >= 0.0):
            raise ValueError(f"start_s must be finite and >= 0, got {start_s!r}")
        if (script == "lead") != (profile is not None):
            raise ValueError(f"a profile is required for script 'lead' only, got {profile!r}")
        ax, ay = float(center_xy[0]), float(center_xy[1])
        if script == "head_on":
            heading_rad = math.atan2(self._y_m - ay, self._x_m - ax)
        elif script == "crossing":
            fx, fy = math.cos(self._angle_rad), math.sin(self._angle_rad)
            left_m = fx * (ay - self._y_m) - fy * (ax - self._x_m)
            turn = -math.pi / 2 if left_m > 0.0 else math.pi / 2
            heading_rad = self._angle_rad + turn
        elif script == "wander" and heading_rad is None:
            heading_rad = float(self._rng.uniform(-math.pi, math.pi))
        if heading_rad is None or not math.isfinite(heading_rad):
            raise ValueError(
                f"heading_rad must be finite for script {script!r}, got {heading_rad!r}"
            )
        if kind == "person":
            half_length_m = half_width_m = PERSON_RADIUS_M
            body = pymunk.Body(PERSON_MASS_KG, math.inf)
            shape: pymunk.Shape = pymunk.Circle(body, PERSON_RADIUS_M)
            default_height_m = PERSON_HEIGHT_M
        else:
            half_length_m, half_width_m = CAR_LENGTH_M / 2, CAR_WIDTH_M / 2
            body = pymunk.Body(CAR_MASS_KG, math.inf)
            shape = pymunk.Poly.create_box(body, (CAR_LENGTH_M, CAR_WIDTH_M))
            default_height_m = CAR_HEIGHT_M
        body.position = (ax, ay)
        body.angle = heading_rad
        shape.filter = pymunk.ShapeFilter(categories=_AGENT_CATEGORY)
        shape.collision_type = _CT_AGENT
        shape.elasticity = AGENT_ELASTICITY
        shape.friction = FRICTION
        label = self._register(
            shape, kind, default_height_m if height_m is None else height_m, script
        )
        agent = _Agent(
            index=len(self._agents),
            label=label,
            kind=kind,
            script=script,
            body=body,
            shape=shape,
            speed_mps=float(speed_mps),
            heading_rad=float(heading_rad),
            half_length_m=half_length_m,
            half_width_m=half_width_m,
            profile=profile,
        )
        self._agents.append(agent)
        self._agent_of_label[label] = agent
        self._agent_of_shape[shape] = agent
        self._space.add(body, shape)

        if profile is None:
            corridor_m = half_length_m + self._stopping_distance_m(agent) + POLITE_MARGIN_M
            corridor_m += POLITE_RESUME_MARGIN_M
            reach_m = math.hypot(corridor_m, half_width_m + POLITE_LATERAL_MARGIN_M)
            self._polite_reach_m = max(self._polite_reach_m, reach_m)
            top_speed_mps = agent.speed_mps
        else:
            # A lead never yields (no corridor); `true_ttc_s` bounds its search by the fastest
            # speed the profile reaches.
            top_speed_mps = max(agent.speed_mps, profile.top_speed_mps)
        self._max_agent_speed_mps = max(self._max_agent_speed_mps, top_speed_mps)
        self._max_agent_extent_m = max(self._max_agent_extent_m, agent.extent_m)

        start_step = math.ceil(start_s / DT_S - 1e-9)
        if start_step <= self._step_count:
            self._start_agent(agent)
        else:
            heapq.heappush(self._events, (start_step, agent.index))
        return label

    # ------------------------------------------------------------------------------------------
    # Agents.

    @staticmethod
    def _stopping_distance_m(agent: _Agent) -> float:
        return agent.speed_mps**2 / (2.0 * AGENT_DECEL_MPS2)

    def _set_agent_velocity(self, agent: _Agent, speed_mps: float) -> None:
        agent.body.velocity = (
            speed_mps * math.cos(agent.heading_rad),
            speed_mps * math.sin(agent.heading_rad),
        )
        if agent.kind == "car":
            # A car points where it drives (its moment is infinite, so nothing else turns it).
            agent.body.angle = agent.heading_rad

    def _sync_wander_heading(self, agent: _Agent) -> None:
        """A wanderer continues from where contacts (walls, others) have sent it."""
        vx, vy = agent.body.velocity
        if vx * vx + vy * vy > 1e-12:
            agent.heading_rad = math.atan2(vy, vx)

    def _schedule_wander(self, agent: _Agent) -> None:
        delay_steps = max(1, round(self._rng.exponential(WANDER_MEAN_INTERVAL_S) / DT_S))
        heapq.heappush(self._events, (self._step_count + delay_steps, agent.index))

    def _drive_lead(self, agent: _Agent) -> None:
        """Set a lead's velocity from its profile at this step's time and schedule the step at
        which it next changes (the next step inside a ramp; none once at the top speed)."""
        profile = agent.profile
        if profile is None:
            raise RuntimeError(f"agent {agent.label} is not a lead")
        t_s = self.t_s
        self._set_agent_velocity(agent, profile.speed_mps(t_s, agent.speed_mps))
        next_s = profile.next_change_s(t_s, agent.speed_mps)
        if math.isfinite(next_s):
            next_step = max(self._step_count + 1, math.ceil(next_s / DT_S - 1e-9))
            heapq.heappush(self._events, (next_step, agent.index))

    def _start_agent(self, agent: _Agent) -> None:
        agent.started = True
        if agent.script == "lead":
            self._drive_lead(agent)
            return
        self._set_agent_velocity(agent, self._yielding.get(agent.index, agent.speed_mps))
        if agent.script == "wander":
            self._schedule_wander(agent)

    def _run_agent_events(self) -> None:
        """Apply every scripted velocity change due at this step (only those agents)."""
        events = self._events
        while events and events[0][0] <= self._step_count:
            _, index = heapq.heappop(events)
            agent = self._agents[index]
            if not agent.started:
                self._start_agent(agent)
                continue
            if agent.script == "lead":
                self._drive_lead(agent)
                continue
            # Only wanderers and leads have events after their start.
            self._sync_wander_heading(agent)
            agent.heading_rad += float(self._rng.normal(0.0, WANDER_TURN_STD_RAD))
            self._set_agent_velocity(agent, self._yielding.get(index, agent.speed_mps))
            self._schedule_wander(agent)

    def _yield_to_ego(self) -> None:
        """Polite agents: brake for the ego in their forward corridor, resume once it has left.

        Candidates are the agents found by a bounding-box query around the ego plus those
        already yielding, never all agents. "lead" agents are left alone: they drive ahead of
        the ego on their own profile (the ego is the one that must not hit them).
        """
        if not self._agents:
            return
        ex, ey, r_e = self._x_m, self._y_m, self._ego_radius_m
        reach_m = self._polite_reach_m + r_e
        bb = pymunk.BB(ex - reach_m, ey - reach_m, ex + reach_m, ey + reach_m)
        candidates = {
            self._agent_of_shape[s].index for s in self._space.bb_query(bb, self._agent_filter)
        }
        candidates.update(self._yielding)
        for index in sorted(candidates):  # sorted: a fixed order keeps runs deterministic
            agent = self._agents[index]
            if not agent.started or agent.speed_mps <= 0.0 or agent.script == "lead":
                continue
            if agent.script == "wander" and index not in self._yielding:
                self._sync_wander_heading(agent)
            ax, ay = agent.body.position
            cos_h, sin_h = math.cos(agent.heading_rad), math.sin(agent.heading_rad)
            along_m = (ex - ax) * cos_h + (ey - ay) * sin_h
            lateral_m = abs((ey - ay) * cos_h - (ex - ax) * sin_h)
            gap_m = along_m - agent.half_length_m - r_e
            corridor_m = self._stopping_distance_m(agent) + POLITE_MARGIN_M
            current_mps = self._yielding.get(index)
            if current_mps is not None:
                corridor_m += POLITE_RESUME_MARGIN_M
            in_corridor = (
                along_m > 0.0
                and gap_m <= corridor_m
                and lateral_m <= agent.half_width_m + r_e + POLITE_LATERAL_MARGIN_M
            )
            if current_mps is None:
                if not in_corridor:
                    continue
                current_mps = agent.speed_mps
            if in_corridor:
                current_mps = max(0.0, current_mps - AGENT_DECEL_MPS2 * DT_S)
                self._yielding[index] = current_mps
            else:
                current_mps = min(agent.speed_mps, current_mps + AGENT_ACCEL_MPS2 * DT_S)
                if current_mps >= agent.speed_mps:
                    del self._yielding[index]
                else:
                    self._yielding[index] = current_mps
            # Touching the agent anyway: restore its scripted direction after any contact.
            self._set_agent_velocity(agent, current_mps)

    # ------------------------------------------------------------------------------------------
    # Stepping.

    def _on_ego_contact(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: object) -> None:
        a, b = arbiter.shapes
        other = b if a is self._ego_shape else a
        self._collisions += 1
        self._ego_contacts += 1
        label = self._label_of_shape.get(other)
        if label is not None:
            self._collided_labels.add(label)

    def _on_ego_separate(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: object) -> None:
        self._ego_contacts -= 1

    def _impose_unicycle(
        self, body: pymunk.Body, gravity: tuple[float, float], damping: float, dt: float
    ) -> None:
        """pymunk velocity callback of the ego: impose the unicycle's velocity every sub-step.

        pymunk integrates positions with the velocities left by the previous sub-step's contact
        solver, then calls this, then solves contacts. Setting the velocity here (not before
        `space.step`) lets the solver remove the part that would drive into an obstacle; set
        before the step, the ego sank into walls by a few centimetres per sub-step (measured).
        """
        angle = body.angle
        body.velocity = (self._speed_mps * math.cos(angle), self._speed_mps * math.sin(angle))
        body.angular_velocity = self._yaw_rate_radps

    def _check_goal(self) -> None:
        if self.distance_to_goal_m() <= GOAL_RADIUS_M:
            self._reached_goal = True

    def step(self, steer_rad: float, accel: float) -> None:
        """Advance the world by `DT_S` with the unicycle command (steer_rad, accel).

        Yaw rate = clip(steer_gain_per_s·steer_rad, ±max_yaw_rate_radps). `accel` is clipped to
        [-1, 1]; speed += (accel·max_accel_mps2 if accel > 0 else accel·max_decel_mps2)·DT_S,
        clipped to [0, max_speed_mps] (no reverse). The new speed and yaw rate are imposed on
        the ego body for each of the `SUBSTEPS` sub-steps; the pose is then read back.

        Raises:
            ValueError: if `steer_rad` or `accel` is not finite.
        """
        if not (math.isfinite(steer_rad) and math.isfinite(accel)):
            raise ValueError(f"steer_rad and accel must be finite, got {steer_rad!r}, {accel!r}")
        vehicle = self._params.vehicle
        limit = vehicle.max_yaw_rate_radps
        yaw_rate = min(max(vehicle.steer_gain_per_s * steer_rad, -limit), limit)
        accel = min(max(accel, -1.0), 1.0)
        accel_mps2 = accel * (vehicle.max_accel_mps2 if accel > 0.0 else vehicle.max_decel_mps2)
        speed = min(max(self._speed_mps + accel_mps2 * DT_S, 0.0), vehicle.max_speed_mps)
        self._speed_mps = speed
        self._yaw_rate_radps = yaw_rate

        self._run_agent_events()
        self._yield_to_ego()

        body = self._ego_body
        body.angular_velocity = yaw_rate
        if self._ego_contacts == 0:
            # Free: the first sub-step already moves with the new command. In contact this would
            # move the ego into the obstacle before the solver sees it (see `_impose_unicycle`).
            angle = body.angle
            body.velocity = (speed * math.cos(angle), speed * math.sin(angle))
        dt_sub = DT_S / SUBSTEPS
        for _ in range(SUBSTEPS):
            self._space.step(dt_sub)

        x, y = body.position
        self._path_length_m += math.hypot(x - self._x_m, y - self._y_m)
        self._x_m, self._y_m = float(x), float(y)
        self._angle_rad = float(body.angle)
        self._trail.append((self._x_m, self._y_m))
        self._step_count += 1
        self._check_goal()

    # ------------------------------------------------------------------------------------------
    # Ground truth.

    def true_ttc_s(self) -> float:
        """Time until the ego's circle touches an obstacle if every velocity stays constant.

        Static shapes: the ego circle cast along its velocity over speed·`TTC_HORIZON_S`. Agents:
        relative translation (circles in closed form, cars by casting the ego circle along the
        relative velocity against the car's box). Only agents that could get within reach in the
        horizon are examined (those whose bounding box meets a box around the swept segment).
        0 while touching something the ego moves into; +inf when nothing would touch within the
        horizon.
        """
        ex, ey, r_e = self._x_m, self._y_m, self._ego_radius_m
        fx, fy = math.cos(self._angle_rad), math.sin(self._angle_rad)
        vx, vy = self._speed_mps * fx, self._speed_mps * fy
        best_s = math.inf
        if self._speed_mps > 0.0:
            end = (ex + vx * TTC_HORIZON_S, ey + vy * TTC_HORIZON_S)
            hit = self._space.segment_query_first((ex, ey), end, r_e, self._static_filter)
            if hit is not None:
                best_s = hit.alpha * TTC_HORIZON_S
        if not self._agents:
            return best_s
        # An agent can touch the ego within the horizon only if it starts within this margin of
        # the ego's swept segment.
        margin_m = (
            AGENT_SPEED_BOUND_FACTOR * self._max_agent_speed_mps * TTC_HORIZON_S
            + self._max_agent_extent_m
            + r_e
        )
        left = min(ex, ex + vx * TTC_HORIZON_S) - margin_m
        bottom = min(ey, ey + vy * TTC_HORIZON_S) - margin_m
        right = max(ex, ex + vx * TTC_HORIZON_S) + margin_m
        top = max(ey, ey + vy * TTC_HORIZON_S) + margin_m
        # The agents pymunk's `bb_query` with that box returned (those whose shape's bounding
        # box meets it), from one batch read of the bodies: no Python work per person.
        table = self._camera_rig(self._params.camera).shapes
        states = self._agent_states(table)
        cars = table.car_index
        if cars.size:
            car_xy = _posed_quads(table.car_local_xy, states[cars])
            low, high = car_xy.min(axis=1), car_xy.max(axis=1)
            near_cars = (
                (low[:, 0] <= right)
                & (left <= high[:, 0])
                & (low[:, 1] <= top)
                & (bottom <= high[:, 1])
            )
            for index in cars[near_cars].tolist():
                # The ego's motion relative to the car, cast against the car's current box.
                avx, avy = float(states[index, 3]), float(states[index, 4])
                rel_end = (ex + (vx - avx) * TTC_HORIZON_S, ey + (vy - avy) * TTC_HORIZON_S)
                hit = self._agents[index].shape.segment_query((ex, ey), rel_end, r_e)
                if hit is not None:
                    best_s = min(best_s, hit.alpha * TTC_HORIZON_S)
        people = table.person_index
        if people.size:
            x, y = states[people, 0], states[people, 1]
            radius = table.agent_radius_m[people]
            people = people[
                (x - radius <= right)
                & (left <= x + radius)
                & (y - radius <= top)
                & (bottom <= y + radius)
            ]
        if people.size:
            rel_xy = states[people, 0:2] - (ex, ey)
            rel_vel = states[people, 3:5] - (vx, vy)
            t_s = _circle_contact_time_s(
                rel_xy, rel_vel, np.full(len(rel_xy), PERSON_RADIUS_M + r_e)
            )
            t_min = float(t_s.min())
            if t_min <= TTC_HORIZON_S:
                best_s = min(best_s, t_min)
        return best_s

    def clearance_m(self) -> float:
        """Distance from the ego's surface to the nearest obstacle surface (negative when
        pushed into one); +inf when nothing is within `CLEARANCE_RANGE_M`."""
        hit = self._space.point_query_nearest(
            (self._x_m, self._y_m), CLEARANCE_RANGE_M + self._ego_radius_m, self._camera_filter
        )
        if hit is None:
            return math.inf
        return hit.distance - self._ego_radius_m

    # ------------------------------------------------------------------------------------------
    # Camera.

    def _camera_rig(self, camera_params: CameraParams) -> _CameraRig:
        rig = self._rig
        object_count = len(self._heights_by_label)
        if rig is not None and rig.shapes.object_count == object_count:
            if rig.params == camera_params:
                return rig
            shapes = rig.shapes
        else:
            shapes = self._shape_table()
        if camera_params.height_px >= 2**15:
            # `render` paints rows with uint16 offsets that must not wrap onto a run.
            raise ValueError(f"height_px must be < 32768, got {camera_params.height_px!r}")
        camera = PinholeCamera.from_hfov(
            camera_params.width_px, camera_params.height_px, camera_params.hfov_deg
        )
        bearings_rad = np.asarray(camera.bearings(), dtype=np.float64)
        shape = (camera.height_px, camera.width_px)
        rig = _CameraRig(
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
        self._rig = rig
        return rig

    def _shape_table(self) -> _ShapeTable:
        """Collect the shapes the camera sees as arrays (O(objects); `_camera_rig` caches it)."""
        circles: list[tuple[float, float, float, int]] = []
        capsules: list[tuple[float, float, float, float, float, int]] = []
        quads: list[tuple[list[tuple[float, float]], int]] = []
        for shape, label in self._label_of_shape.items():
            if shape in self._agent_of_shape:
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
        agents = self._agents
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
        return _ShapeTable(
            object_count=len(self._heights_by_label),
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
            car_local_xy=np.asarray(
                [_quad_vertices(a.shape) for a in cars], dtype=np.float64
            ).reshape(-1, 4, 2),
            state_columns=np.asarray(
                [position, position + 1, angle, velocity, velocity + 1], dtype=np.intp
            ),
            float_stride=layout.float_stride,
            buffer=pymunk.batch.Buffer(),
        )

    def _agent_states(self, table: _ShapeTable) -> np.ndarray:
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
        pymunk.batch.get_space_bodies(self._space, _BODY_FIELDS, buffer)
        ids = np.frombuffer(buffer.int_buf(), dtype=np.uintp)
        records = np.frombuffer(buffer.float_buf(), dtype=np.float64).reshape(
            -1, table.float_stride
        )
        slot = np.minimum(np.searchsorted(table.sorted_body_ids, ids), count - 1)
        match = table.sorted_body_ids[slot] == ids
        if np.count_nonzero(match) != count:
            raise RuntimeError("an agent's body is missing from the pymunk space")
        states = np.empty((count, 5))
        states[table.agent_of_sorted[slot[match]]] = records[match][:, table.state_columns]
        return states

    def _cast_columns(self, rig: _CameraRig) -> tuple[np.ndarray, np.ndarray]:
        """What each column's ray hits first: labels (W,) uint16 (0: nothing) and alpha (W,),
        the hit's fraction of the ray length (+inf: nothing).

        The same answers as `self._space.segment_query_first(ego, end(col), 0.0,
        self._camera_filter)` per column, computed for all columns at once by `_cast_rays`.
        Agents farther than their extent from the view wedge (or beyond `max_range_m`) are
        left out first, so the cost grows with the agents in view.
        """
        cam_params = rig.params
        ex, ey = self._x_m, self._y_m
        angles = self._angle_rad + rig.bearings_rad
        # The same ray ends as the per-column pymunk queries used.
        dx = (ex + rig.ray_length_m * np.cos(angles)) - ex
        dy = (ey + rig.ray_length_m * np.sin(angles)) - ey
        fx, fy = math.cos(self._angle_rad), math.sin(self._angle_rad)
        table = rig.shapes
        people = cars = np.empty(0, dtype=np.intp)
        cars_xy = np.empty((0, 4, 2))
        states = self._agent_states(table)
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
                cars_xy = _posed_quads(table.car_local_xy[car_keep], states[cars])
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

    def _heights(self) -> np.ndarray:
        if self._heights_array is None:
            self._heights_array = np.asarray(self._heights_by_label, dtype=np.float64)
        return self._heights_array

    def render(
        self, camera_params: CameraParams | None = None
    ) -> tuple[np.ndarray, np.ndarray, dict[int, float]]:
        """Render the ego camera: `render_spans` without the column spans."""
        labels, depth, true_tau_s, _ = self.render_spans(camera_params)
        return labels, depth, true_tau_s

    def render_spans(
        self, camera_params: CameraParams | None = None
    ) -> tuple[np.ndarray, np.ndarray, dict[int, float], np.ndarray]:
        """Render the ego camera (default: the camera of the current params).

        One ray per column from the ego centre along heading + bearing(col), long enough for a
        depth of `max_range_m` along the optical axis. With Z the hit's depth along the axis, the
        object covers the rows whose centres r + 0.5 lie in [v_top, v_bot] with
        v_top = cy - fx·(height_m - mount_height_m)/Z and v_bot = cy + fx·mount_height_m/Z.
        Only the nearest hit per column is drawn (2.5-D).

        Returns:
            labels: (H, W) uint16, 0 where nothing is seen.
            depth_m: (H, W) float32 depth along the optical axis, +inf where nothing is seen.
            true_tau_s: per visible label, Z at the label's nearest column divided by the closing
                speed along the optical axis, -(v_obj - v_ego)·forward (translation only);
                +inf when it is not approaching.
            column_span_px: (W, 2) the exact [v_top, v_bot] of each visible column's object,
                clipped to [0, H], NaN for columns without a painted row: what a soft
                segmentation mask gives at the object's top and bottom edge, the pixels
                there partly covered (`Frame.column_span_px`).
        """
        cam_params = self._params.camera if camera_params is None else camera_params
        rig = self._camera_rig(cam_params)
        camera = rig.camera
        height = camera.height_px
        labels_col, column_alpha = self._cast_columns(rig)
        hit_mask = labels_col > 0
        # Depth along the axis: hit distance·cos(bearing) = alpha·ray_length·cos = alpha·range.
        depth_col = np.maximum(column_alpha * cam_params.max_range_m, MIN_DEPTH_M)
        heights = self._heights()[labels_col]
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

        true_tau_s = self._true_tau(labels_col[visible], depth_col[visible])
        span = np.stack([np.clip(v_top, 0.0, height), np.clip(v_bot, 0.0, height)], axis=1)
        span[~visible] = np.nan
        return labels, depth, true_tau_s, span

    def _true_tau(self, labels: np.ndarray, depths_m: np.ndarray) -> dict[int, float]:
        """τ per label from the depth at its nearest column and the closing speed.

        Translation only, as the report's τ = s/ṡ assumes (constant velocity, zero yaw): the
        ego's own rotation also changes the depth along the axis for an instant, but a
        fitted τ follows the translation (adding ω·Z·tan(bearing) to the closing speed made
        the head_on median error 4 % → 10-15 %, the truth jumping with every steering move).
        """
        if labels.size == 0:
            return {}
        order = np.lexsort((depths_m, labels))
        sorted_labels = labels[order]
        first = np.flatnonzero(np.r_[True, sorted_labels[1:] != sorted_labels[:-1]])
        fx, fy = math.cos(self._angle_rad), math.sin(self._angle_rad)
        tau: dict[int, float] = {}
        for label, depth_m in zip(
            sorted_labels[first].tolist(), depths_m[order][first].tolist(), strict=True
        ):
            closing_mps = self._speed_mps
            agent = self._agent_of_label.get(label)
            if agent is not None:
                avx, avy = agent.body.velocity
                closing_mps -= avx * fx + avy * fy
            tau[label] = depth_m / closing_mps if closing_mps > MIN_CLOSING_MPS else math.inf
        return tau

    def guidance(self) -> tuple[float, float]:
        """The guidance command u^d = (θ_d, a_d).

        θ_d is the bearing of the goal centre relative to the heading, in (-pi, pi], positive to
        the left; a_d = clip(speed_gain_per_s·(v_wanted - speed), -1, 1) with v_wanted the cruise
        speed times clip(1 + cos θ_d, AWAY_SPEED_FRAC, 1), or 0 once the goal has been reached.
        The factor is 1 while the goal is ahead (|θ_d| <= 90°) and falls to AWAY_SPEED_FRAC as
        it comes behind: a vehicle heading away from its goal (pushed aside, escorting a car
        that blocks the turn it wants) slows down to turn instead of cruising on.
        """
        vehicle = self._params.vehicle
        bearing = _wrap_angle(
            math.atan2(self._goal_xy[1] - self._y_m, self._goal_xy[0] - self._x_m) - self._angle_rad
        )
        away = min(max(1.0 + math.cos(bearing), AWAY_SPEED_FRAC), 1.0)
        wanted_mps = 0.0 if self._reached_goal else vehicle.cruise_speed_mps * away
        accel = min(max(vehicle.speed_gain_per_s * (wanted_mps - self._speed_mps), -1.0), 1.0)
        return bearing, accel

    def frame(self) -> Frame:
        """Render the camera and fill the guidance: the pipeline's input for this tick."""
        labels, depth_m, true_tau_s, span = self.render_spans()
        desired_bearing_rad, desired_accel = self.guidance()
        return Frame(
            labels=labels,
            depth_m=depth_m,
            t_s=self.t_s,
            dt_s=DT_S,
            desired_bearing_rad=desired_bearing_rad,
            desired_accel=desired_accel,
            speed_mps=self._speed_mps,
            heading_rad=self.heading_rad,
            true_tau_s=true_tau_s,
            column_span_px=span,
        )

    # ------------------------------------------------------------------------------------------
    # Display.

    def _static_arrays(self) -> dict[str, np.ndarray]:
        if self._static_cache is None:
            boxes = np.asarray(self._static_boxes, dtype=np.float64).reshape(-1, 7)
            walls = np.asarray(self._static_walls, dtype=np.float64).reshape(-1, 7)
            poles = np.asarray(self._static_poles, dtype=np.float64).reshape(-1, 5)
            self._static_cache = {
                "box_labels": boxes[:, 0].astype(np.uint16),
                "box_centers_xy": boxes[:, 1:3],
                "box_sizes_m": boxes[:, 3:5],
                "box_angles_rad": boxes[:, 5],
                "box_heights_m": boxes[:, 6],
                "wall_labels": walls[:, 0].astype(np.uint16),
                "wall_endpoints_xy": walls[:, 1:5].reshape(-1, 2, 2),
                "wall_thickness_m": walls[:, 5],
                "wall_heights_m": walls[:, 6],
                "pole_labels": poles[:, 0].astype(np.uint16),
                "pole_centers_xy": poles[:, 1:3],
                "pole_radii_m": poles[:, 3],
                "pole_heights_m": poles[:, 4],
            }
        return self._static_cache

    def snapshot(self) -> WorldSnapshot:
        """Copy what the UI draws out of the world (O(number of objects))."""
        static = self._static_arrays()
        people = [a for a in self._agents if a.kind == "person"]
        cars = [a for a in self._agents if a.kind == "car"]
        heights = self._heights()
        people_xy = np.asarray([tuple(a.body.position) for a in people], dtype=np.float64).reshape(
            -1, 2
        )
        people_labels = np.asarray([a.label for a in people], dtype=np.uint16)
        cars_xy = np.asarray([tuple(a.body.position) for a in cars], dtype=np.float64).reshape(
            -1, 2
        )
        cars_angle = np.asarray([a.body.angle for a in cars], dtype=np.float64)
        cars_labels = np.asarray([a.label for a in cars], dtype=np.uint16)
        n_boxes, n_poles = len(static["box_labels"]), len(static["pole_labels"])
        return WorldSnapshot(
            t_s=self.t_s,
            ego_pose=(self._x_m, self._y_m, self.heading_rad),
            ego_radius_m=self._ego_radius_m,
            speed_mps=self._speed_mps,
            trail_xy=_readonly(np.asarray(self._trail, dtype=np.float64).reshape(-1, 2)),
            goal=(*self._goal_xy, GOAL_RADIUS_M),
            collisions=self._collisions,
            reached_goal=self._reached_goal,
            done=self.done,
            box_centers_xy=_readonly(np.concatenate([static["box_centers_xy"], cars_xy])),
            box_sizes_m=_readonly(
                np.concatenate(
                    [static["box_sizes_m"], np.tile((CAR_LENGTH_M, CAR_WIDTH_M), (len(cars), 1))]
                )
            ),
            box_angles_rad=_readonly(np.concatenate([static["box_angles_rad"], cars_angle])),
            box_heights_m=_readonly(
                np.concatenate([static["box_heights_m"], heights[cars_labels]])
            ),
            box_labels=_readonly(np.concatenate([static["box_labels"], cars_labels])),
            box_is_agent=_readonly(np.arange(n_boxes + len(cars)) >= n_boxes),
            wall_endpoints_xy=_readonly(static["wall_endpoints_xy"].copy()),
            wall_thickness_m=_readonly(static["wall_thickness_m"].copy()),
            wall_heights_m=_readonly(static["wall_heights_m"].copy()),
            wall_labels=_readonly(static["wall_labels"].copy()),
            circle_centers_xy=_readonly(np.concatenate([static["pole_centers_xy"], people_xy])),
            circle_radii_m=_readonly(
                np.concatenate([static["pole_radii_m"], np.full(len(people), PERSON_RADIUS_M)])
            ),
            circle_heights_m=_readonly(
                np.concatenate([static["pole_heights_m"], heights[people_labels]])
            ),
            circle_labels=_readonly(np.concatenate([static["pole_labels"], people_labels])),
            circle_is_agent=_readonly(np.arange(n_poles + len(people)) >= n_poles),
        )


# ----------------------------------------------------------------------------------------------
# Scenarios.

#: Time limits [s] of the scenarios with a fixed one (crowd's scales with its arena).
_TIME_LIMITS_S = {
    "open_road": 40.0,
    "head_on": 60.0,
    "crossing": 60.0,
    "slalom": 60.0,
    "cul_de_sac": 40.0,
    # A follower at 2-2.5 m/s behind the lead covers the 95 m in 38-48 s, plus the stand.
    "follow": 60.0,
}
#: Crowd arena: side = max(CROWD_MIN_SIDE_M, sqrt(N)·CROWD_SIDE_PER_SQRT_AGENT_M), so the density
#: stays at most one person per 36 m² (walkable) whatever N.
CROWD_MIN_SIDE_M = 40.0
CROWD_SIDE_PER_SQRT_AGENT_M = 6.0
#: The ego starts this far inside the arena's near wall; the goal is as far from the far wall.
CROWD_START_MARGIN_M = 3.0
#: Nothing spawns within this distance of the ego's start or of the goal centre [m].
CROWD_SPAWN_CLEARANCE_M = 4.0
#: People spawn one per cell of a grid with this pitch [m], jittered inside the cell, so they
#: never overlap each other or a wall at the start.
CROWD_CELL_M = 2.0
#: follow: the lead car's centre starts this far ahead on the ego's line [m] (uniform), so its
#: rear is 10-14 m ahead of the ego's centre.
FOLLOW_LEAD_X_RANGE_M = (12.0, 16.0)
#: Its speed until it brakes [m/s] (uniform): clearly below the nominal cruise (4 m/s), so an
#: ego that keeps its cruise catches up within a few seconds.
FOLLOW_LEAD_SPEED_RANGE_MPS = (2.0, 2.8)
#: When it brakes [s] (uniform): by then the ego, at cruise from ~2 s on, has caught up and is
#: following.
FOLLOW_BRAKE_AT_RANGE_S = (6.0, 10.0)
#: How hard it brakes [m/s²] (uniform): hard, yet below the ego's default max_decel_mps2 (6), so
#: a follower at a safe distance can stop behind it.
FOLLOW_BRAKE_RANGE_MPS2 = (4.0, 5.0)
#: How long it stands after stopping [s] (uniform).
FOLLOW_STAND_RANGE_S = (1.0, 2.0)
#: Then it accelerates at this rate [m/s²] to this speed [m/s] and keeps it: well above the
#: nominal cruise, so it pulls away, passes the goal and drives on.
FOLLOW_ACCEL_MPS2 = 1.5
FOLLOW_TOP_SPEED_MPS = 7.0


def _build_open_road(world: World, agents: int | None) -> None:
    del world, agents  # nothing on the road


def _build_head_on(world: World, agents: int | None) -> None:
    rng = world.rng
    world.add_agent(
        (float(rng.uniform(43.0, 47.0)), 0.0),
        kind="car",
        script="head_on",
        speed_mps=float(rng.uniform(2.3, 2.7)),
    )


def _build_crossing(world: World, agents: int | None) -> None:
    rng = world.rng
    count = DEFAULT_CROSSING_AGENTS if agents is None else agents
    # Crossing points spread evenly along the route; each agent reaches the route about when an
    # ego that accelerates from rest to the nominal cruise speed (a ~1 s lag) would get there,
    # give or take a second, so ignoring it is not an option.
    xs = np.linspace(14.0, 54.0, count) if count > 1 else np.array([30.0] * count)
    first_side = 1.0 if rng.random() < 0.5 else -1.0
    for i, x_m in enumerate(xs.tolist()):
        kind: AgentKind = "car" if i % 3 == 1 else "person"
        if kind == "car":
            speed_mps, lead_m = float(rng.uniform(3.0, 5.0)), 20.0
        else:
            speed_mps, lead_m = float(rng.uniform(1.0, 1.6)), 8.0
        arrival_s = x_m / NOMINAL_CRUISE_MPS + 1.0 + float(rng.uniform(-1.0, 1.0))
        side = first_side if i % 2 == 0 else -first_side
        start_s = max(0.0, arrival_s - lead_m / speed_mps)
        world.add_agent(
            (x_m, side * lead_m), kind=kind, script="crossing", speed_mps=speed_mps, start_s=start_s
        )


def _build_slalom(world: World, agents: int | None) -> None:
    del agents
    rng = world.rng
    # Six obstacles 8 m apart on alternating sides, each reaching 0.5 m across the centre line
    # (an ego on the centre line would hit every one). The far side of each is open, so the
    # passage beside an obstacle is wider than 2.5 m; weaving ~2.6 m laterally per 8 m is within
    # the default yaw-rate limit at cruise speed.
    reach_m = 0.5
    box_size_m = 1.5
    for i in range(6):
        x_m = 12.0 + 8.0 * i + float(rng.uniform(-0.5, 0.5))
        side = 1.0 if i % 2 == 0 else -1.0
        if i % 3 == 1:
            world.add_box(
                (x_m, side * (box_size_m / 2 - reach_m)),
                (box_size_m, box_size_m),
                height_m=BOX_HEIGHT_M,
            )
        else:
            world.add_pole(
                (x_m, side * (POLE_RADIUS_M - reach_m)),
                radius_m=POLE_RADIUS_M,
                height_m=POLE_HEIGHT_M,
            )


def _crowd_side_m(count: int) -> float:
    return max(CROWD_MIN_SIDE_M, math.sqrt(count) * CROWD_SIDE_PER_SQRT_AGENT_M)


def _build_crowd(world: World, agents: int | None) -> None:
    count = DEFAULT_CROWD_AGENTS if agents is None else agents
    side_m = _crowd_side_m(count)
    x0, x1 = -CROWD_START_MARGIN_M, side_m - CROWD_START_MARGIN_M
    y0, y1 = -side_m / 2, side_m / 2
    for a, b in (
        ((x0, y0), (x1, y0)),
        ((x1, y0), (x1, y1)),
        ((x1, y1), (x0, y1)),
        ((x0, y1), (x0, y0)),
    ):
        world.add_wall(a, b)
    if count == 0:
        return
    rng = world.rng
    cells = int(side_m // CROWD_CELL_M)
    centres = (np.arange(cells) + 0.5) * CROWD_CELL_M
    cx, cy = np.meshgrid(x0 + centres, y0 + centres, indexing="ij")
    cx, cy = cx.ravel(), cy.ravel()
    # Keep the person's surface 0.15 m inside its cell: clear of the wall (radius 0.1 m) and of
    # the neighbours.
    jitter_m = CROWD_CELL_M / 2 - PERSON_RADIUS_M - 0.15
    keep_out_m = CROWD_SPAWN_CLEARANCE_M + PERSON_RADIUS_M + jitter_m * math.sqrt(2.0)
    gx, gy = world.goal_xy
    free = (np.hypot(cx, cy) >= keep_out_m) & (np.hypot(cx - gx, cy - gy) >= keep_out_m)
    free_index = np.flatnonzero(free)
    chosen = np.sort(rng.choice(free_index, size=count, replace=False))
    xy = np.stack([cx[chosen], cy[chosen]], axis=1) + rng.uniform(
        -jitter_m, jitter_m, size=(count, 2)
    )
    headings = rng.uniform(-math.pi, math.pi, size=count)
    speeds = rng.uniform(*WANDER_SPEED_RANGE_MPS, size=count)
    for (x_m, y_m), heading, speed in zip(
        xy.tolist(), headings.tolist(), speeds.tolist(), strict=True
    ):
        world.add_agent(
            (x_m, y_m), kind="person", script="wander", speed_mps=speed, heading_rad=heading
        )


def _build_cul_de_sac(world: World, agents: int | None) -> None:
    del agents
    # A U open toward the ego: mouth at x = 20 m, back wall at x = 28 m, 8 m wide inside. The
    # goal lies 3 m behind the back wall, so the guidance points into the trap.
    mouth_m, back_m, half_width_m = 20.0, 28.0, 4.0
    world.add_wall((back_m, -half_width_m), (back_m, half_width_m))
    world.add_wall((mouth_m, half_width_m), (back_m, half_width_m))
    world.add_wall((mouth_m, -half_width_m), (back_m, -half_width_m))


def _build_follow(world: World, agents: int | None) -> None:
    del agents
    rng = world.rng
    # The lead drives along +x on the ego's line (the ego starts at the origin heading +x).
    x_m = float(rng.uniform(*FOLLOW_LEAD_X_RANGE_M))
    speed_mps = float(rng.uniform(*FOLLOW_LEAD_SPEED_RANGE_MPS))
    profile = LeadProfile(
        brake_at_s=float(rng.uniform(*FOLLOW_BRAKE_AT_RANGE_S)),
        brake_mps2=float(rng.uniform(*FOLLOW_BRAKE_RANGE_MPS2)),
        stand_s=float(rng.uniform(*FOLLOW_STAND_RANGE_S)),
        accel_mps2=FOLLOW_ACCEL_MPS2,
        top_speed_mps=FOLLOW_TOP_SPEED_MPS,
    )
    world.add_agent(
        (x_m, 0.0),
        kind="car",
        script="lead",
        speed_mps=speed_mps,
        heading_rad=0.0,
        profile=profile,
    )


_BUILDERS = {
    "open_road": _build_open_road,
    "head_on": _build_head_on,
    "crossing": _build_crossing,
    "slalom": _build_slalom,
    "crowd": _build_crowd,
    "cul_de_sac": _build_cul_de_sac,
    "follow": _build_follow,
}

_GOALS_XY = {
    "open_road": (60.0, 0.0),
    "head_on": (70.0, 0.0),
    "crossing": (60.0, 0.0),
    "slalom": (60.0, 0.0),
    "cul_de_sac": (31.0, 0.0),
    # Far enough that the ego, once the lead has pulled away, is back at cruise well before it.
    "follow": (95.0, 0.0),
}


def make_world(
    scenario: str,
    *,
    seed: int,
    params: Params,
    agents: int | None = None,
    perturbation: Perturbation | None = None,
) -> World:
    """Build a scenario's world; the ego starts at the origin, heading +x, at rest.

    The scenarios: "open_road" (nothing on the road), "head_on" (a car drives at the ego),
    "crossing" (people and cars cross the route), "slalom" (poles and a box on alternating
    sides), "crowd" (wandering people in a walled arena), "cul_de_sac" (the goal lies behind a
    U-shaped trap: stopping short is right) and "follow" (a slower lead car ahead on the ego's
    line brakes hard to a stop at a seeded time, stands, then drives away faster than the
    cruise: follow it without contact, then speed up again; it drives on past the goal).

    Args:
        scenario: one of `SCENARIOS`.
        seed: seed of the world's random generator (same seed, same world, same run).
        params: parameter snapshot (vehicle and camera sections).
        agents: number of agents for "crowd" (default 50) and "crossing" (default 5); the other
            scenarios ignore it. Must be an integer in [0, MAX_AGENTS] when given.
        perturbation: applied after the scenario is built (`World.apply_perturbation`); None
            changes nothing.

    Raises:
        UnknownScenarioError: for an unknown scenario (the message lists the valid ones).
        ValueError: if `agents` is not an integer in [0, MAX_AGENTS].
    """
    if scenario not in _BUILDERS:
        raise UnknownScenarioError(scenario)
    if agents is not None and (
        isinstance(agents, bool)
        or not isinstance(agents, int | np.integer)
        or not 0 <= agents <= MAX_AGENTS
    ):
        raise ValueError(f"agents must be an integer in [0, {MAX_AGENTS}], got {agents!r}")
    agents = None if agents is None else int(agents)
    if scenario == "crowd":
        count = DEFAULT_CROWD_AGENTS if agents is None else agents
        side_m = _crowd_side_m(count)
        distance_m = side_m - 2 * CROWD_START_MARGIN_M
        goal_xy = (distance_m, 0.0)
        time_limit_s = 2.0 * distance_m / NOMINAL_CRUISE_MPS + 20.0
    else:
        goal_xy = _GOALS_XY[scenario]
        time_limit_s = _TIME_LIMITS_S[scenario]
    world = World(params, seed=seed, scenario=scenario, goal_xy=goal_xy, time_limit_s=time_limit_s)
    _BUILDERS[scenario](world, agents)
    if perturbation is not None:
        world.apply_perturbation(perturbation)
    return world
