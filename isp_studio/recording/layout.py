"""The channel layout of a recording: topics, message schemas and metadata keys.

One place says what a recording holds; the writer, the reader and `docs/recording.md` follow it.
JSON messages are msgspec Structs, encoded with msgspec: JSON has no infinity, and msgspec writes
every non-finite float as `null` (the `--json` contract). Which infinity a `null` stands for is
fixed per field (`NULL_MEANS`): potentials are never `+inf` or NaN, so a `null` potential is
`-inf`; a `null` metric is whatever non-finite value the metric had (inf for a TTC never
measured, NaN for a median over nothing).

Change anything a reader relies on, and `SCHEMA_VERSION` goes up: the reader refuses any other
version with one clear message.
"""

from __future__ import annotations

import enum
from typing import Any, Final, TypeVar

import msgspec

S = TypeVar("S", bound=msgspec.Struct)

#: The version of this layout, written into every recording's metadata.
SCHEMA_VERSION: Final = 1

#: The MCAP header's profile (the file is not a ROS bag: no ROS profile).
PROFILE: Final = ""

#: Metadata record names.
METADATA_RUN: Final = "isp_studio.run"
#: Attachment holding the preset the recording started with (YAML, as saved by the studio).
PRESET_ATTACHMENT: Final = "preset.yaml"
PRESET_MEDIA_TYPE: Final = "application/yaml"

#: Coordinate frames of the scene, the transforms and the images.
WORLD_FRAME: Final = "world"
EGO_FRAME: Final = "ego"
CAMERA_FRAME: Final = "camera"


class Topic(enum.StrEnum):
    """Every topic a recording may hold."""

    LABELS = "/camera/labels"
    DEPTH = "/camera/depth"
    FRAME = "/camera/frame"
    COMMAND = "/decision/command"
    PARAMS = "/decision/params"
    PROFILES = "/decision/profiles"
    METRICS = "/run/metrics"
    TAU = "/views/tau"
    HARD_FIELD = "/views/hard_field"
    COMBINED = "/views/combined"
    SCENE = "/world/scene"
    TRANSFORMS = "/world/transforms"


class Group(enum.StrEnum):
    """Channel groups that `--record-channels` switches on or off.

    The replay core (labels, the camera frame's odometry and guidance, the command and the
    parameter snapshot) is always recorded, every frame: without it nothing can be replayed.
    """

    DEPTH = "depth"
    VIEWS = "views"
    PROFILES = "profiles"
    METRICS = "metrics"
    WORLD = "world"


#: Topics of each optional group.
GROUP_TOPICS: Final = {
    Group.DEPTH: (Topic.DEPTH,),
    Group.VIEWS: (Topic.TAU, Topic.HARD_FIELD, Topic.COMBINED),
    Group.PROFILES: (Topic.PROFILES,),
    Group.METRICS: (Topic.METRICS,),
    Group.WORLD: (Topic.SCENE, Topic.TRANSFORMS),
}
#: Topics recorded whatever the options.
CORE_TOPICS: Final = (Topic.LABELS, Topic.FRAME, Topic.COMMAND, Topic.PARAMS)
#: Groups recorded when nothing is said (depth is 1.2 MB a frame before compression: ask for it).
DEFAULT_GROUPS: Final = frozenset({Group.VIEWS, Group.PROFILES, Group.METRICS, Group.WORLD})


class CameraFrame(msgspec.Struct, kw_only=True):
    """`/camera/frame`: what the pipeline reads besides the label image (one per label image).

    Attributes mirror `isp.frame.Frame`; `frame` counts from 0 at the first recorded frame.
    `column_span_px` is one [top, bottom] pair per image column (`null` for a column without
    an object), or absent: the label heights are then measured in whole pixels.
    """

    frame: int
    t_s: float
    dt_s: float
    desired_bearing_rad: float
    desired_accel: float
    speed_mps: float
    heading_rad: float
    column_span_px: list[tuple[float, float] | None] | None = None


class CommandMessage(msgspec.Struct, kw_only=True):
    """`/decision/command`: the command the controller chose for this frame."""

    frame: int
    t_s: float
    steer_rad: float
    accel: float
    column: int
    desired_column: int
    blocked: bool
    braking_adequate: bool


class ParamsMessage(msgspec.Struct, kw_only=True):
    """`/decision/params`: the parameter snapshot from this frame on (written when it changes).

    `params` is `Params.to_dict()`: sections → keys → values, as in a preset file.
    """

    frame: int
    t_s: float
    params: dict[str, dict[str, Any]]


class ProfilesMessage(msgspec.Struct, kw_only=True):
    """`/decision/profiles`: the per-column profiles of Algorithms 1 and 2 (W values each).

    `null` in a potential profile is `-inf` (a hard constraint); rates, `a_max` and the bias
    profiles are always finite.
    """

    frame: int
    t_s: float
    band_start_row: int
    band_stop_row: int
    band_potential: list[float | None]
    band_rate: list[float]
    eroded_potential: list[float | None]
    eroded_rate: list[float]
    a_max: list[float]
    guidance_bias: list[float]
    control_set_bias: list[float]
    h_profile: list[float | None]


class MetricsMessage(msgspec.Struct, kw_only=True):
    """`/run/metrics`: the run's metrics so far (the keys of `isp-studio run --json`)."""

    frame: int
    t_s: float
    scenario: str
    preset: str
    seed: int
    agents: int | None
    collisions: int
    reached_goal: bool
    time_to_goal_s: float | None
    min_ttc_s: float | None
    min_clearance_m: float | None
    path_length_m: float
    frames: int
    sim_time_s: float
    wall_time_s: float
    pipeline_ms_median: float | None
    pipeline_ms_p95: float | None
    tau_rel_error_median: float | None
    tau_rel_error_p90: float | None
    stopped_short: bool


#: The JSON-schema channels: topic → (schema name, Struct).
JSON_CHANNELS: Final[dict[Topic, tuple[str, type[msgspec.Struct]]]] = {
    Topic.FRAME: ("isp_studio.CameraFrame", CameraFrame),
    Topic.COMMAND: ("isp_studio.Command", CommandMessage),
    Topic.PARAMS: ("isp_studio.Params", ParamsMessage),
    Topic.PROFILES: ("isp_studio.Profiles", ProfilesMessage),
    Topic.METRICS: ("isp_studio.Metrics", MetricsMessage),
}

#: The foxglove schema of every other topic.
FOXGLOVE_SCHEMAS: Final = {
    Topic.LABELS: "foxglove.RawImage",
    Topic.DEPTH: "foxglove.RawImage",
    Topic.TAU: "foxglove.CompressedImage",
    Topic.HARD_FIELD: "foxglove.CompressedImage",
    Topic.COMBINED: "foxglove.CompressedImage",
    Topic.SCENE: "foxglove.SceneUpdate",
    Topic.TRANSFORMS: "foxglove.FrameTransforms",
}

#: Encodings of the raw images.
LABELS_ENCODING: Final = "mono16"
DEPTH_ENCODING: Final = "32FC1"


def message(struct: type[S], source: object, **values: Any) -> S:
    """A message Struct whose fields are taken from `source`'s attributes of the same names,
    except those given in `values`."""
    names = [name for name in struct.__struct_fields__ if name not in values]
    return struct(**{name: getattr(source, name) for name in names}, **values)


def json_schema(struct: type[msgspec.Struct]) -> bytes:
    """The JSON Schema of a message Struct, as the bytes a channel's schema record holds.

    msgspec puts a Struct under `$defs` behind a `$ref`; the messages here hold only numbers,
    strings, lists and plain objects, so the definition itself is the whole schema, and a
    reader that does not resolve references (a plot panel) sees the fields directly.
    """
    schema = msgspec.json.schema(struct)
    definitions = schema.get("$defs", {})
    if len(definitions) == 1:
        (schema,) = definitions.values()
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    return msgspec.json.encode(schema)


def topics_for(groups: frozenset[Group]) -> tuple[Topic, ...]:
    """Every topic recorded with `groups` switched on, core topics first."""
    optional = [topic for group in Group if group in groups for topic in GROUP_TOPICS[group]]
    return (*CORE_TOPICS, *optional)


def parse_groups(text: str) -> frozenset[Group]:
    """`views,world` → the groups; `none` (or an empty string) → only the replay core.

    Raises:
        ValueError: naming an unknown group and the known ones.
    """
    names = [part.strip() for part in text.split(",") if part.strip()]
    if names == ["none"]:
        return frozenset()
    known = {group.value: group for group in Group}
    unknown = [name for name in names if name not in known]
    if unknown:
        raise ValueError(
            f"unknown channel group {unknown[0]!r} (one of: {', '.join(known)}, or none)"
        )
    return frozenset(known[name] for name in names)
