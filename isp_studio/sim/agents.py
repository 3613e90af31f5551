"""Scripted agents: their state, their scripts and their polite yielding to the ego.

Agents are dynamic bodies (people: circles, cars: boxes, both with infinite moment). Their
velocity is set by their script only when the script changes it (a start time, a wandering
heading change, a step of a lead car's braking or acceleration ramp, yielding to the ego): a
constant velocity costs nothing per step, and a tick does no Python work per agent. Scheduled
changes sit in a heap of (step index, agent index) owned by the world. Agents are "polite"
(the report's Problem 1 assumes that others avoid causing a collision): a moving agent whose
forward corridor holds the ego within its stopping distance + `POLITE_MARGIN_M`, now or within
its stopping time as the ego moves on, brakes to a stop and resumes once the ego has left the
corridor, and a wanderer does not turn to face the ego that close. Contacts between agents
turn them but never leave one faster than its own pace (`keep_pace`). A "lead" car (the
`follow` scenario) is the exception: it drives ahead of the ego on its own `LeadProfile` and
never yields.

The functions here change the agents, the event heap and the yielding table they are given;
`isp_studio.sim2d.World` owns all three (and the generator) on its thread.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
import pymunk

from .bodies import DT_S, AgentKind, AgentScript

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
#: Contacts with the ego can push an agent faster than its script says (`keep_pace` only undoes
#: what contacts between agents do); `true_ttc_s` allows for agents this many times faster
#: when it bounds the region it searches.
AGENT_SPEED_BOUND_FACTOR = 2.0
#: Wandering: mean time between heading changes [s] (exponential) and their spread [rad].
WANDER_MEAN_INTERVAL_S = 3.0
WANDER_TURN_STD_RAD = 0.8
#: Wandering people walk at a speed drawn uniformly from this range [m/s].
WANDER_SPEED_RANGE_MPS = (0.6, 1.4)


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


class Agent:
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


def stopping_distance_m(agent: Agent) -> float:
    """v² / (2·AGENT_DECEL_MPS2) for the agent's scripted speed v [m]."""
    return agent.speed_mps**2 / (2.0 * AGENT_DECEL_MPS2)


def polite_reach_m(agent: Agent) -> float:
    """The largest distance from the agent's centre to a point of its polite corridor, the
    resume margin included and the ego's radius left out [m]."""
    corridor_m = agent.half_length_m + stopping_distance_m(agent) + POLITE_MARGIN_M
    corridor_m += POLITE_RESUME_MARGIN_M
    return math.hypot(corridor_m, agent.half_width_m + POLITE_LATERAL_MARGIN_M)


def set_velocity(agent: Agent, speed_mps: float) -> None:
    """Drive the agent at `speed_mps` along its heading."""
    agent.body.velocity = (
        speed_mps * math.cos(agent.heading_rad),
        speed_mps * math.sin(agent.heading_rad),
    )
    if agent.kind == "car":
        # A car points where it drives (its moment is infinite, so nothing else turns it).
        agent.body.angle = agent.heading_rad


def keep_pace(agents: Iterable[Agent], yielding: dict[int, float]) -> None:
    """Slow each of `agents` that a contact sent faster than its own pace back to that pace,
    keeping the direction the contact gave it ("lead" agents are left to their profile).

    Its pace is its speed while yielding to the ego (in `yielding`), else its scripted speed.
    Agents bounce elastically (e = 1), and a bounce between equal masses hands one the
    other's speed: a walker crossing 0.5 m in front of the standing ego, run into by another,
    left at 1.34 m/s toward the ego, faster than it walks (true time to contact 0.39 s, crowd
    seed 45, the default preset). A person pushed by a passer-by turns, and may be slowed, but
    walks on at its own pace.
    """
    for agent in agents:
        if agent.script == "lead":
            continue
        vx, vy = agent.body.velocity
        speed_mps = math.hypot(vx, vy)
        pace_mps = yielding.get(agent.index, agent.speed_mps)
        if speed_mps > pace_mps:
            scale = pace_mps / speed_mps
            agent.body.velocity = (vx * scale, vy * scale)


def sync_wander_heading(agent: Agent) -> None:
    """A wanderer continues from where contacts (walls, others) have sent it."""
    vx, vy = agent.body.velocity
    if vx * vx + vy * vy > 1e-12:
        agent.heading_rad = math.atan2(vy, vx)


def schedule_wander(
    agent: Agent, events: list[tuple[int, int]], *, step_count: int, rng: np.random.Generator
) -> None:
    """Push the wanderer's next heading change (an exponential delay drawn from `rng`)."""
    delay_steps = max(1, round(rng.exponential(WANDER_MEAN_INTERVAL_S) / DT_S))
    heapq.heappush(events, (step_count + delay_steps, agent.index))


def drive_lead(agent: Agent, events: list[tuple[int, int]], *, step_count: int) -> None:
    """Set a lead's velocity from its profile at this step's time and schedule the step at
    which it next changes (the next step inside a ramp; none once at the top speed)."""
    profile = agent.profile
    if profile is None:
        raise RuntimeError(f"agent {agent.label} is not a lead")
    t_s = step_count * DT_S
    set_velocity(agent, profile.speed_mps(t_s, agent.speed_mps))
    next_s = profile.next_change_s(t_s, agent.speed_mps)
    if math.isfinite(next_s):
        next_step = max(step_count + 1, math.ceil(next_s / DT_S - 1e-9))
        heapq.heappush(events, (next_step, agent.index))


def start_agent(
    agent: Agent,
    events: list[tuple[int, int]],
    yielding: dict[int, float],
    *,
    step_count: int,
    rng: np.random.Generator,
) -> None:
    """Start the agent's script at this step."""
    agent.started = True
    if agent.script == "lead":
        drive_lead(agent, events, step_count=step_count)
        return
    set_velocity(agent, yielding.get(agent.index, agent.speed_mps))
    if agent.script == "wander":
        schedule_wander(agent, events, step_count=step_count, rng=rng)


def run_events(
    agents: Sequence[Agent],
    events: list[tuple[int, int]],
    yielding: dict[int, float],
    *,
    step_count: int,
    rng: np.random.Generator,
    ego_xy: tuple[float, float],
    ego_radius_m: float,
) -> None:
    """Apply every scripted velocity change due at `step_count` (only those agents).

    A wanderer's heading change that would put the ego in its polite corridor (within its
    stopping distance + `POLITE_MARGIN_M`) is not taken: it keeps its heading. Turning to face
    someone that close leaves no room to stop (crowd seed 7, the crowd preset: a person passing
    1 m beside the stopped ego turned 59° into it and touched it 0.3 s later), which the
    report's polite agents never do. The turn is drawn either way, so the generator's stream is
    the same.
    """
    while events and events[0][0] <= step_count:
        _, index = heapq.heappop(events)
        agent = agents[index]
        if not agent.started:
            start_agent(agent, events, yielding, step_count=step_count, rng=rng)
            continue
        if agent.script == "lead":
            drive_lead(agent, events, step_count=step_count)
            continue
        # Only wanderers and leads have events after their start.
        sync_wander_heading(agent)
        heading_rad = agent.heading_rad + float(rng.normal(0.0, WANDER_TURN_STD_RAD))
        if not ego_in_corridor(
            agent,
            heading_rad,
            ego_xy=ego_xy,
            ego_radius_m=ego_radius_m,
            length_m=stopping_distance_m(agent) + POLITE_MARGIN_M,
        ):
            agent.heading_rad = heading_rad
        set_velocity(agent, yielding.get(index, agent.speed_mps))
        schedule_wander(agent, events, step_count=step_count, rng=rng)


def ego_in_corridor(
    agent: Agent,
    heading_rad: float,
    *,
    ego_xy: tuple[float, float],
    ego_radius_m: float,
    length_m: float,
) -> bool:
    """Whether the ego lies in the agent's forward corridor along `heading_rad`.

    The corridor starts at the agent's front and runs `length_m` ahead (a gap measured to the
    ego's surface), `agent.half_width_m + ego_radius_m + POLITE_LATERAL_MARGIN_M` to each side of
    the line through the agent's centre.
    """
    ex, ey = ego_xy
    ax, ay = agent.body.position
    cos_h, sin_h = math.cos(heading_rad), math.sin(heading_rad)
    along_m = (ex - ax) * cos_h + (ey - ay) * sin_h
    lateral_m = abs((ey - ay) * cos_h - (ex - ax) * sin_h)
    return (
        along_m > 0.0
        and along_m - agent.half_length_m - ego_radius_m <= length_m
        and lateral_m <= agent.half_width_m + ego_radius_m + POLITE_LATERAL_MARGIN_M
    )


#: Times at which `ego_enters_corridor` looks ahead, as fractions of the agent's stopping time.
LOOK_AHEAD_FRACTIONS = (0.0, 0.25, 0.5, 0.75, 1.0)


def stopping_time_s(agent: Agent) -> float:
    """v / AGENT_DECEL_MPS2 for the agent's scripted speed v [s]."""
    return agent.speed_mps / AGENT_DECEL_MPS2


def ego_enters_corridor(
    agent: Agent,
    *,
    ego_xy: tuple[float, float],
    ego_velocity: tuple[float, float],
    ego_radius_m: float,
    length_m: float,
) -> bool:
    """Whether the ego is in the agent's forward corridor now or will be within the agent's
    stopping time, the ego keeping its velocity `ego_velocity` (sampled at
    `LOOK_AHEAD_FRACTIONS`).

    The corridor already spans the agent's own stopping distance, so only the ego's motion is
    looked ahead. A walker whose path the ego is about to cross beside it must brake before
    the ego is there: by then it is closer than it can stop, and walks into the ego's side.
    """
    vx, vy = ego_velocity
    horizon_s = stopping_time_s(agent)
    for fraction in LOOK_AHEAD_FRACTIONS:
        t_s = fraction * horizon_s
        ahead_xy = (ego_xy[0] + vx * t_s, ego_xy[1] + vy * t_s)
        if ego_in_corridor(
            agent,
            agent.heading_rad,
            ego_xy=ahead_xy,
            ego_radius_m=ego_radius_m,
            length_m=length_m,
        ):
            return True
    return False


def yield_to_ego(
    agents: Sequence[Agent],
    candidates: Iterable[int],
    yielding: dict[int, float],
    *,
    ego_xy: tuple[float, float],
    ego_radius_m: float,
    ego_velocity: tuple[float, float] = (0.0, 0.0),
) -> None:
    """Polite agents: brake for the ego in their forward corridor, now or within their stopping
    time (`ego_enters_corridor`), and resume once it has left.

    `candidates` are the indices of the agents near the ego (the world's bounding-box query)
    plus those already yielding; `yielding` maps an agent braking for (or recovering from) the
    ego to its current speed and is updated. "lead" agents are left alone: they drive ahead of
    the ego on their own profile (the ego is the one that must not hit them).
    """
    for index in sorted(candidates):  # sorted: a fixed order keeps runs deterministic
        agent = agents[index]
        if not agent.started or agent.speed_mps <= 0.0 or agent.script == "lead":
            continue
        if agent.script == "wander" and index not in yielding:
            sync_wander_heading(agent)
        corridor_m = stopping_distance_m(agent) + POLITE_MARGIN_M
        current_mps = yielding.get(index)
        if current_mps is not None:
            corridor_m += POLITE_RESUME_MARGIN_M
        in_corridor = ego_enters_corridor(
            agent,
            ego_xy=ego_xy,
            ego_velocity=ego_velocity,
            ego_radius_m=ego_radius_m,
            length_m=corridor_m,
        )
        if current_mps is None:
            if not in_corridor:
                continue
            current_mps = agent.speed_mps
        if in_corridor:
            current_mps = max(0.0, current_mps - AGENT_DECEL_MPS2 * DT_S)
            yielding[index] = current_mps
        else:
            current_mps = min(agent.speed_mps, current_mps + AGENT_ACCEL_MPS2 * DT_S)
            if current_mps >= agent.speed_mps:
                del yielding[index]
            else:
                yielding[index] = current_mps
        # Touching the agent anyway: restore its scripted direction after any contact.
        set_velocity(agent, current_mps)
