"""Ground truth for the metrics: time to collision, clearance and τ per visible label.

All of it assumes that every velocity stays constant over the look-ahead (translation only, as
the report's τ = s/ṡ does). The functions read the pymunk space and the agents' batch-read
states; they change nothing.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
import pymunk

from .agents import AGENT_SPEED_BOUND_FACTOR, Agent
from .bodies import PERSON_RADIUS_M
from .camera import ShapeTable, posed_quads

#: Look-ahead of `true_ttc_s` [s]: contacts later than this count as "not approaching". Any
#: regression threshold is far below it, and it bounds the agents considered to a region whose
#: size does not grow with the number of agents.
TTC_HORIZON_S = 10.0
#: `clearance_m` looks this far for obstacles [m]; beyond it the clearance is +inf.
CLEARANCE_RANGE_M = 100.0
#: Closing speeds below this [m/s] count as "not approaching" (τ = +inf) rather than a huge τ
#: from rounding noise.
MIN_CLOSING_MPS = 1e-9


def circle_contact_time_s(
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


def static_ttc_s(
    space: pymunk.Space,
    shape_filter: pymunk.ShapeFilter,
    *,
    ego_xy: tuple[float, float],
    angle_rad: float,
    speed_mps: float,
    ego_radius_m: float,
) -> float:
    """Time until the ego's circle, cast along its velocity over speed·`TTC_HORIZON_S`, touches
    a shape that `shape_filter` lets through (the static ones); +inf if none."""
    ex, ey = ego_xy
    fx, fy = math.cos(angle_rad), math.sin(angle_rad)
    vx, vy = speed_mps * fx, speed_mps * fy
    best_s = math.inf
    if speed_mps > 0.0:
        end = (ex + vx * TTC_HORIZON_S, ey + vy * TTC_HORIZON_S)
        hit = space.segment_query_first((ex, ey), end, ego_radius_m, shape_filter)
        if hit is not None:
            best_s = hit.alpha * TTC_HORIZON_S
    return best_s


def agent_ttc_s(
    agents: Sequence[Agent],
    table: ShapeTable,
    states: np.ndarray,
    *,
    ego_xy: tuple[float, float],
    angle_rad: float,
    speed_mps: float,
    ego_radius_m: float,
    max_agent_speed_mps: float,
    max_agent_extent_m: float,
) -> float:
    """Time until the ego's circle touches an agent if every velocity stays constant; +inf
    when none would within `TTC_HORIZON_S`.

    Relative translation: people (circles) in closed form, cars by casting the ego circle along
    the relative velocity against the car's box. Only agents that could get within reach in the
    horizon are examined (those whose bounding box meets a box around the swept segment).

    Args:
        agents: the agents in index order; table and states: their `ShapeTable` and
            `agent_states` rows.
        max_agent_speed_mps, max_agent_extent_m: the largest scripted speed and extent.
    """
    ex, ey, r_e = ego_xy[0], ego_xy[1], ego_radius_m
    fx, fy = math.cos(angle_rad), math.sin(angle_rad)
    vx, vy = speed_mps * fx, speed_mps * fy
    best_s = math.inf
    # An agent can touch the ego within the horizon only if it starts within this margin of
    # the ego's swept segment.
    margin_m = (
        AGENT_SPEED_BOUND_FACTOR * max_agent_speed_mps * TTC_HORIZON_S + max_agent_extent_m + r_e
    )
    left = min(ex, ex + vx * TTC_HORIZON_S) - margin_m
    bottom = min(ey, ey + vy * TTC_HORIZON_S) - margin_m
    right = max(ex, ex + vx * TTC_HORIZON_S) + margin_m
    top = max(ey, ey + vy * TTC_HORIZON_S) + margin_m
    # The agents pymunk's `bb_query` with that box returned (those whose shape's bounding
    # box meets it), from one batch read of the bodies: no Python work per person.
    cars = table.car_index
    if cars.size:
        car_xy = posed_quads(table.car_local_xy, states[cars])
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
            hit = agents[index].shape.segment_query((ex, ey), rel_end, r_e)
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
        t_s = circle_contact_time_s(rel_xy, rel_vel, np.full(len(rel_xy), PERSON_RADIUS_M + r_e))
        t_min = float(t_s.min())
        if t_min <= TTC_HORIZON_S:
            best_s = min(best_s, t_min)
    return best_s


def clearance_m(
    space: pymunk.Space,
    shape_filter: pymunk.ShapeFilter,
    *,
    ego_xy: tuple[float, float],
    ego_radius_m: float,
) -> float:
    """Distance from the ego's surface to the nearest surface `shape_filter` lets through
    (negative when pushed into one); +inf when nothing is within `CLEARANCE_RANGE_M`."""
    hit = space.point_query_nearest(ego_xy, CLEARANCE_RANGE_M + ego_radius_m, shape_filter)
    if hit is None:
        return math.inf
    return hit.distance - ego_radius_m


def true_tau_s(
    labels: np.ndarray,
    depths_m: np.ndarray,
    *,
    agent_of_label: Mapping[int, Agent],
    angle_rad: float,
    speed_mps: float,
) -> dict[int, float]:
    """τ per label from the depth at its nearest column and the closing speed.

    Translation only, as the report's τ = s/ṡ assumes (constant velocity, zero yaw): the
    ego's own rotation also changes the depth along the axis for an instant, but a
    fitted τ follows the translation (adding ω·Z·tan(bearing) to the closing speed made
    the head_on median error 4 % → 10-15 %, the truth jumping with every steering move).

    Args:
        labels, depths_m: (N,) the label and depth of every visible column.
        agent_of_label: the agents by label (the other labels stand still).
        angle_rad, speed_mps: the ego's heading and forward speed.
    """
    if labels.size == 0:
        return {}
    order = np.lexsort((depths_m, labels))
    sorted_labels = labels[order]
    first = np.flatnonzero(np.r_[True, sorted_labels[1:] != sorted_labels[:-1]])
    fx, fy = math.cos(angle_rad), math.sin(angle_rad)
    tau: dict[int, float] = {}
    for label, depth_m in zip(
        sorted_labels[first].tolist(), depths_m[order][first].tolist(), strict=True
    ):
        closing_mps = speed_mps
        agent = agent_of_label.get(label)
        if agent is not None:
            avx, avy = agent.body.velocity
            closing_mps -= avx * fx + avy * fy
        tau[label] = depth_m / closing_mps if closing_mps > MIN_CLOSING_MPS else math.inf
    return tau
