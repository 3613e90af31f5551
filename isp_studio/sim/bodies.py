"""What the 2-D world is made of: its tick, its bodies' sizes and materials, the collision
categories and the kinds of objects (see `isp_studio.sim2d` for the conventions)."""

from __future__ import annotations

from typing import Literal

# ----------------------------------------------------------------------------------------------
# The tick.

#: Control and camera period [s]: the 30 Hz the studio streams at.
DT_S = 1.0 / 30.0
#: pymunk sub-steps per `DT_S`. At the 40 m/s speed limit of VehicleParams the ego moves 0.33 m
#: per sub-step, less than its smallest radius (0.1 m) plus pymunk's 0.1 m collision slop plus a
#: 0.2 m wall; at the default 6 m/s it moves 5 cm.
SUBSTEPS = 4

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
#: keep their speed at walls and in the crowd (and no faster: `agents.keep_pace`); the ego has
#: e = 0, so its contacts are plastic.
AGENT_ELASTICITY = 1.0
STATIC_ELASTICITY = 1.0
EGO_ELASTICITY = 0.0
#: No friction anywhere: the ego slides along a wall instead of sticking to it.
FRICTION = 0.0

# ----------------------------------------------------------------------------------------------
# Collision categories (ShapeFilter bits) and collision types.

EGO_CATEGORY = 0b001
STATIC_CATEGORY = 0b010
AGENT_CATEGORY = 0b100
CT_EGO = 1
CT_STATIC = 2
CT_AGENT = 3

# ----------------------------------------------------------------------------------------------
# Kinds.

ObjectKind = Literal["wall", "box", "pole", "person", "car"]
AgentKind = Literal["person", "car"]
#: "constant": constant velocity along `heading_rad`. "crossing": constant velocity
#: perpendicular to the ego's route, toward it. "head_on": constant velocity toward the ego's
#: position at creation. "wander": random heading changes at random times. "lead": along
#: `heading_rad` with the speed of its `LeadProfile` over time (never yields to the ego). Each
#: starts at `start_s` (standing still before).
AgentScript = Literal["constant", "crossing", "head_on", "wander", "lead"]
