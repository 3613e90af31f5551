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

The world owns the pymunk space, the ego, the label registry, the agents' state and the tick;
its parts live beside it in `isp_studio.sim`: `bodies` (sizes, materials, collision
categories), `agents` (the scripts and polite yielding), `camera` (the numpy ray-caster and the
"2.5-D" rendering), `truth` (time to collision, clearance, τ per label) and `scenarios` (the
registry and builders). The names other code uses are importable from here.

Threading: a `World` and its pymunk objects belong to one thread (the sim thread). Other threads
read `World.snapshot()` (frozen, read-only arrays) and never touch the world.
"""

from __future__ import annotations

import heapq
import math
import types
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import pymunk

from .isp.frame import Frame
from .isp.params import CameraParams, Params

# `X as X`: re-exported, unused here (other modules and the tests read `sim2d.X`).
from .sim import agents as scripts
from .sim import camera, truth
from .sim.agents import AGENT_SPEED_BOUND_FACTOR as AGENT_SPEED_BOUND_FACTOR
from .sim.agents import POLITE_MARGIN_M as POLITE_MARGIN_M
from .sim.agents import (
    Agent,
    LeadProfile,
)
from .sim.bodies import (
    AGENT_CATEGORY,
    AGENT_ELASTICITY,
    BOX_HEIGHT_M,
    CAR_HEIGHT_M,
    CAR_LENGTH_M,
    CAR_MASS_KG,
    CAR_WIDTH_M,
    CT_AGENT,
    CT_EGO,
    CT_STATIC,
    DT_S,
    EGO_CATEGORY,
    EGO_ELASTICITY,
    EGO_MASS_KG,
    FRICTION,
    PERSON_HEIGHT_M,
    PERSON_MASS_KG,
    PERSON_RADIUS_M,
    POLE_HEIGHT_M,
    POLE_RADIUS_M,
    STATIC_CATEGORY,
    STATIC_ELASTICITY,
    SUBSTEPS,
    WALL_HEIGHT_M,
    WALL_THICKNESS_M,
    AgentKind,
    AgentScript,
    ObjectKind,
)
from .sim.camera import MIN_DEPTH_M as MIN_DEPTH_M
from .sim.camera import CameraRig, ShapeTable
from .sim.scenarios import AGENT_DEFAULTS as AGENT_DEFAULTS
from .sim.scenarios import CROWD_SPAWN_CLEARANCE_M as CROWD_SPAWN_CLEARANCE_M
from .sim.scenarios import DEFAULT_CROSSING_AGENTS as DEFAULT_CROSSING_AGENTS
from .sim.scenarios import DEFAULT_CROWD_AGENTS as DEFAULT_CROWD_AGENTS
from .sim.scenarios import (
    MAX_AGENTS,
    REGISTRY,
    SCENARIOS,
    SCENARIOS_WITH_AGENTS,
    UnknownScenarioError,
)
from .sim.scenarios import NOMINAL_CRUISE_MPS as NOMINAL_CRUISE_MPS
from .sim.truth import TTC_HORIZON_S as TTC_HORIZON_S

__all__ = [
    "AGENT_DEFAULTS",
    "DT_S",
    "GOAL_RADIUS_M",
    "MAX_AGENTS",
    "SCENARIOS",
    "SCENARIOS_WITH_AGENTS",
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

#: Points kept in the ego's trail for display: about 67 s at 30 Hz, bounded memory.
TRAIL_MAX_POINTS = 2000
#: Radius of every scenario's goal disc [m].
GOAL_RADIUS_M = 2.0
#: The guidance's wanted speed with the goal behind, as a fraction of the cruise speed (see
#: `World.guidance`).
AWAY_SPEED_FRAC = 0.25

_AGENT_SCRIPTS = ("constant", "crossing", "head_on", "wander", "lead")
_AGENT_KINDS = ("person", "car")
_MAX_LABEL = np.iinfo(np.uint16).max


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


def _wrap_angle(angle_rad: float) -> float:
    """`angle_rad` wrapped into (-pi, pi]."""
    wrapped = math.remainder(angle_rad, math.tau)
    return math.pi if wrapped == -math.pi else wrapped


def _readonly(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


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
        for other_type in (CT_STATIC, CT_AGENT):
            self._space.on_collision(
                CT_EGO, other_type, begin=self._on_ego_contact, separate=self._on_ego_separate
            )
        # Agents touching each other during a step: after it, none is left faster than its pace.
        self._bumped: set[int] = set()
        self._space.on_collision(CT_AGENT, CT_AGENT, post_solve=self._on_agents_touch)
        self._camera_filter = pymunk.ShapeFilter(mask=STATIC_CATEGORY | AGENT_CATEGORY)
        self._static_filter = pymunk.ShapeFilter(mask=STATIC_CATEGORY)
        self._agent_filter = pymunk.ShapeFilter(mask=AGENT_CATEGORY)

        radius_m = params.vehicle.radius_m
        self._ego_body = pymunk.Body(EGO_MASS_KG, math.inf)
        self._ego_shape = pymunk.Circle(self._ego_body, radius_m)
        self._ego_shape.filter = pymunk.ShapeFilter(categories=EGO_CATEGORY)
        self._ego_shape.collision_type = CT_EGO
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
        self._agents: list[Agent] = []
        self._agent_of_label: dict[int, Agent] = {}
        self._agent_of_shape: dict[pymunk.Shape, Agent] = {}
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
        self._rig: CameraRig | None = None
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
        shape.filter = pymunk.ShapeFilter(categories=STATIC_CATEGORY)
        shape.collision_type = CT_STATIC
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
        shape.filter = pymunk.ShapeFilter(categories=AGENT_CATEGORY)
        shape.collision_type = CT_AGENT
        shape.elasticity = AGENT_ELASTICITY
        shape.friction = FRICTION
        label = self._register(
            shape, kind, default_height_m if height_m is None else height_m, script
        )
        agent = Agent(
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
            self._polite_reach_m = max(self._polite_reach_m, scripts.polite_reach_m(agent))
            top_speed_mps = agent.speed_mps
        else:
            # A lead never yields (no corridor); `true_ttc_s` bounds its search by the fastest
            # speed the profile reaches.
            top_speed_mps = max(agent.speed_mps, profile.top_speed_mps)
        self._max_agent_speed_mps = max(self._max_agent_speed_mps, top_speed_mps)
        self._max_agent_extent_m = max(self._max_agent_extent_m, agent.extent_m)

        start_step = math.ceil(start_s / DT_S - 1e-9)
        if start_step <= self._step_count:
            scripts.start_agent(
                agent, self._events, self._yielding, step_count=self._step_count, rng=self._rng
            )
        else:
            heapq.heappush(self._events, (start_step, agent.index))
        return label

    # ------------------------------------------------------------------------------------------
    # Agents.

    def _yield_to_ego(self) -> None:
        """Polite agents (`scripts.yield_to_ego`) among those a bounding-box query around the ego
        finds plus those already yielding, never all agents."""
        if not self._agents:
            return
        ex, ey, r_e = self._x_m, self._y_m, self._ego_radius_m
        v = self._speed_mps
        velocity = (v * math.cos(self._angle_rad), v * math.sin(self._angle_rad))
        # Agents look ahead over their stopping time: an ego that far away counts too.
        look_ahead_s = self._max_agent_speed_mps / scripts.AGENT_DECEL_MPS2
        reach_m = self._polite_reach_m + r_e + abs(v) * look_ahead_s
        bb = pymunk.BB(ex - reach_m, ey - reach_m, ex + reach_m, ey + reach_m)
        candidates = {
            self._agent_of_shape[s].index for s in self._space.bb_query(bb, self._agent_filter)
        }
        candidates.update(self._yielding)
        scripts.yield_to_ego(
            self._agents,
            candidates,
            self._yielding,
            ego_xy=(ex, ey),
            ego_radius_m=r_e,
            ego_velocity=velocity,
        )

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

    def _on_agents_touch(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: object) -> None:
        for shape in arbiter.shapes:
            self._bumped.add(self._agent_of_shape[shape].index)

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

        scripts.run_events(
            self._agents,
            self._events,
            self._yielding,
            step_count=self._step_count,
            rng=self._rng,
            ego_xy=(self._x_m, self._y_m),
            ego_radius_m=self._ego_radius_m,
        )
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
        if self._bumped:
            scripts.keep_pace((self._agents[i] for i in self._bumped), self._yielding)
            self._bumped.clear()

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

        Static shapes: the ego circle cast along its velocity over speed·`TTC_HORIZON_S`
        (`truth.static_ttc_s`). Agents: relative translation (`truth.agent_ttc_s`). 0 while
        touching something the ego moves into; +inf when nothing would touch within the
        horizon.
        """
        ego_xy = (self._x_m, self._y_m)
        best_s = truth.static_ttc_s(
            self._space,
            self._static_filter,
            ego_xy=ego_xy,
            angle_rad=self._angle_rad,
            speed_mps=self._speed_mps,
            ego_radius_m=self._ego_radius_m,
        )
        if not self._agents:
            return best_s
        table = self._camera_rig(self._params.camera).shapes
        agent_s = truth.agent_ttc_s(
            self._agents,
            table,
            self._agent_states(table),
            ego_xy=ego_xy,
            angle_rad=self._angle_rad,
            speed_mps=self._speed_mps,
            ego_radius_m=self._ego_radius_m,
            max_agent_speed_mps=self._max_agent_speed_mps,
            max_agent_extent_m=self._max_agent_extent_m,
        )
        return min(best_s, agent_s)

    def clearance_m(self) -> float:
        """Distance from the ego's surface to the nearest obstacle surface (negative when
        pushed into one); +inf when nothing is within `truth.CLEARANCE_RANGE_M`."""
        return truth.clearance_m(
            self._space,
            self._camera_filter,
            ego_xy=(self._x_m, self._y_m),
            ego_radius_m=self._ego_radius_m,
        )

    # ------------------------------------------------------------------------------------------
    # Camera.

    def _camera_rig(self, camera_params: CameraParams) -> CameraRig:
        rig = self._rig
        object_count = len(self._heights_by_label)
        if rig is not None and rig.shapes.object_count == object_count:
            if rig.params == camera_params:
                return rig
            shapes = rig.shapes
        else:
            shapes = self._shape_table()
        rig = camera.build_rig(camera_params, shapes)
        self._rig = rig
        return rig

    def _shape_table(self) -> ShapeTable:
        return camera.shape_table(
            self._label_of_shape,
            self._agent_of_shape,
            self._agents,
            object_count=len(self._heights_by_label),
        )

    def _agent_states(self, table: ShapeTable) -> np.ndarray:
        return camera.agent_states(self._space, table)

    def _cast_columns(self, rig: CameraRig) -> tuple[np.ndarray, np.ndarray]:
        """`camera.cast_columns` from the ego: the same answers as
        `self._space.segment_query_first(ego, end(col), 0.0, self._camera_filter)` per column."""
        return camera.cast_columns(
            rig,
            self._agent_states(rig.shapes),
            ego_xy=(self._x_m, self._y_m),
            angle_rad=self._angle_rad,
        )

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
        labels_col, column_alpha = self._cast_columns(rig)
        labels, depth, visible, depth_col, span = camera.paint_columns(
            rig, labels_col, column_alpha, self._heights()
        )
        true_tau_s = self._true_tau(labels_col[visible], depth_col[visible])
        return labels, depth, true_tau_s, span

    def _true_tau(self, labels: np.ndarray, depths_m: np.ndarray) -> dict[int, float]:
        """τ per label from the depth at its nearest column and the closing speed
        (`truth.true_tau_s`)."""
        return truth.true_tau_s(
            labels,
            depths_m,
            agent_of_label=self._agent_of_label,
            angle_rad=self._angle_rad,
            speed_mps=self._speed_mps,
        )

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
    entry = REGISTRY.get(scenario)
    if entry is None:
        raise UnknownScenarioError(scenario)
    if agents is not None and (
        isinstance(agents, bool)
        or not isinstance(agents, int | np.integer)
        or not 0 <= agents <= MAX_AGENTS
    ):
        raise ValueError(f"agents must be an integer in [0, {MAX_AGENTS}], got {agents!r}")
    agents = None if agents is None else int(agents)
    goal_xy, time_limit_s = entry.goal_and_time_limit(agents)
    world = World(params, seed=seed, scenario=scenario, goal_xy=goal_xy, time_limit_s=time_limit_s)
    entry.build(world, agents)
    if perturbation is not None:
        world.apply_perturbation(perturbation)
    return world
