"""The scenarios: the registry of their names, goals and time limits, and their builders.

A builder adds a scenario's obstacles and agents to a fresh `World` (ego at the origin, heading
+x, at rest), drawing everything random from the world's generator; `isp_studio.sim2d.make_world`
picks one by name.
"""

from __future__ import annotations

import math
import types
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .agents import WANDER_SPEED_RANGE_MPS, LeadProfile
from .bodies import BOX_HEIGHT_M, PERSON_RADIUS_M, POLE_HEIGHT_M, POLE_RADIUS_M, AgentKind

if TYPE_CHECKING:
    from ..sim2d import World

#: Largest `agents` accepted by `make_world` (the crowd scenario's design point).
MAX_AGENTS = 1000
#: Crowd agents when `agents` is None.
DEFAULT_CROWD_AGENTS = 50
#: Crossing agents when `agents` is None (the brief asks for 4-6).
DEFAULT_CROSSING_AGENTS = 5
#: Time budget of the crowd scenario assumes this cruise speed [m/s] (the default of
#: VehicleParams), so a preset's tuned cruise speed does not change the scenario itself.
NOMINAL_CRUISE_MPS = 4.0


class UnknownScenarioError(ValueError):
    """`make_world` was given a scenario name that does not exist."""

    def __init__(self, scenario: str) -> None:  # SCENARIOS is defined below, with the registry
        super().__init__(f"unknown scenario {scenario!r}; valid scenarios: {', '.join(SCENARIOS)}")
        self.scenario = scenario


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


def crowd_side_m(count: int) -> float:
    return max(CROWD_MIN_SIDE_M, math.sqrt(count) * CROWD_SIDE_PER_SQRT_AGENT_M)


def _build_crowd(world: World, agents: int | None) -> None:
    count = DEFAULT_CROWD_AGENTS if agents is None else agents
    side_m = crowd_side_m(count)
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


def _crowd_arena(count: int) -> tuple[tuple[float, float], float]:
    """The crowd's goal and time limit: across its arena, whose side grows with `count`."""
    distance_m = crowd_side_m(count) - 2 * CROWD_START_MARGIN_M
    return (distance_m, 0.0), 2.0 * distance_m / NOMINAL_CRUISE_MPS + 20.0


@dataclass(frozen=True)
class Scenario:
    """One entry of the scenario registry.

    Attributes:
        build: adds the scenario's obstacles and agents to a fresh world, given `make_world`'s
            `agents` (None: the default).
        goal_xy: centre of the goal [m]; time_limit_s: the run ends then [s]. Both are ignored
            when `arena` is given.
        default_agents: the agent count when `agents` is None; None for a scenario with a fixed
            cast, which takes no agent count.
        arena: the goal and time limit for an agent count, for a scenario whose layout grows
            with it (the crowd's arena).
    """

    build: Callable[[World, int | None], None]
    goal_xy: tuple[float, float] = (0.0, 0.0)
    time_limit_s: float = 0.0
    default_agents: int | None = None
    arena: Callable[[int], tuple[tuple[float, float], float]] | None = None

    def goal_and_time_limit(self, agents: int | None) -> tuple[tuple[float, float], float]:
        """The goal centre [m] and time limit [s] of a world with `agents` (None: default)."""
        if self.arena is None:
            return self.goal_xy, self.time_limit_s
        count = self.default_agents if agents is None else agents
        if count is None:
            raise ValueError("a scenario with an arena needs an agent count or a default")
        return self.arena(count)


#: Every scenario by name, in the order the command line and the studio list them.
REGISTRY: Mapping[str, Scenario] = types.MappingProxyType(
    {
        "open_road": Scenario(_build_open_road, goal_xy=(60.0, 0.0), time_limit_s=40.0),
        "head_on": Scenario(_build_head_on, goal_xy=(70.0, 0.0), time_limit_s=60.0),
        "crossing": Scenario(
            _build_crossing,
            goal_xy=(60.0, 0.0),
            time_limit_s=60.0,
            default_agents=DEFAULT_CROSSING_AGENTS,
        ),
        "slalom": Scenario(_build_slalom, goal_xy=(60.0, 0.0), time_limit_s=60.0),
        "crowd": Scenario(_build_crowd, default_agents=DEFAULT_CROWD_AGENTS, arena=_crowd_arena),
        "cul_de_sac": Scenario(_build_cul_de_sac, goal_xy=(31.0, 0.0), time_limit_s=40.0),
        # The goal is far enough that the ego, once the lead has pulled away, is back at cruise
        # well before it. A follower at 2-2.5 m/s behind the lead covers the 95 m in 38-48 s,
        # plus the stand.
        "follow": Scenario(_build_follow, goal_xy=(95.0, 0.0), time_limit_s=60.0),
    }
)
#: The scenario names.
SCENARIOS: tuple[str, ...] = tuple(REGISTRY)
#: The scenarios that take an agent count, with their default count.
AGENT_DEFAULTS: Mapping[str, int] = types.MappingProxyType(
    {
        name: scenario.default_agents
        for name, scenario in REGISTRY.items()
        if scenario.default_agents is not None
    }
)
#: The scenarios whose agent count `make_world`'s `agents` sets (the others have a fixed cast).
SCENARIOS_WITH_AGENTS: tuple[str, ...] = tuple(AGENT_DEFAULTS)
