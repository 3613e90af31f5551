"""Write a run into one MCAP file that Foxglove opens (layout: `layout.py`, docs/recording.md).

`Recorder(path, ...)` opens the file with the foxglove SDK, in a `foxglove.Context` of its own
(the SDK's global context would mix the channels of two recordings), writes the run's metadata
and the preset as an attachment, and `record(tick, world)` writes one tick. Timestamps are
simulation time in nanoseconds, never the wall clock.

Crash safety: the file is flushed after the first frame and then every `flush_period_s` of wall
time, so a process killed with SIGKILL leaves every record up to the last flush readable (MCAP
chunks are written whole at a flush).

A recording never makes the run fail: the first error while writing (a full disk, a vanished
folder) closes the recording, is said once on stderr, and every later `record` does nothing.
Only opening the file raises (`RecordingError`), before the run starts.
"""

from __future__ import annotations

import math
import platform
import sys
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from typing import Any, TextIO

import cv2
import foxglove
import msgspec
import numpy as np
from foxglove.channels import (
    CompressedImageChannel,
    FrameTransformsChannel,
    RawImageChannel,
    SceneUpdateChannel,
)
from foxglove.mcap import MCAPWriteOptions
from foxglove.messages import (
    Color,
    CompressedImage,
    CubePrimitive,
    CylinderPrimitive,
    FrameTransform,
    FrameTransforms,
    LinePrimitive,
    Point3,
    Pose,
    Quaternion,
    RawImage,
    SceneEntity,
    SceneUpdate,
    Timestamp,
    Vector3,
)

from .. import render
from ..isp.params import Params
from ..preset import Preset, dump_preset
from ..runtime import Session, Tick
from ..sim2d import WorldSnapshot
from . import layout
from .layout import Group, Topic


class RecordingError(ValueError):
    """A recording that cannot be opened or read; the message names the file and the problem."""


@dataclass(frozen=True)
class RecordOptions:
    """What a recording holds and how often.

    Attributes:
        groups: the optional channel groups to record (the replay core is always recorded).
        display_hz: rate of the display channels (views, profiles, metrics, world) in
            simulated time; the replay core is recorded every frame whatever this says.
        flush_period_s: wall time between flushes (what a crash can lose at most).
        jpeg_quality: quality of the view images (0-100).
        view_step: the views keep every `view_step`-th row and column (2: a 640×480 camera's
            views are 320×240). Colouring and JPEG-encoding three full 640×480 views cost
            about 8 ms a display frame on the 2-core machine; the label image, which replay
            reads, is always recorded whole.
    """

    groups: frozenset[Group] = layout.DEFAULT_GROUPS
    display_hz: float = 5.0
    flush_period_s: float = 1.0
    jpeg_quality: int = 80
    view_step: int = 2

    def __post_init__(self) -> None:
        if not (math.isfinite(self.display_hz) and self.display_hz > 0):
            raise ValueError(f"display_hz must be a finite number > 0, got {self.display_hz}")
        if not (math.isfinite(self.flush_period_s) and self.flush_period_s > 0):
            raise ValueError(f"flush_period_s must be > 0, got {self.flush_period_s}")
        if self.view_step < 1:
            raise ValueError(f"view_step must be >= 1, got {self.view_step}")
        if not 0 <= self.jpeg_quality <= 100:
            raise ValueError(f"jpeg_quality must be in [0, 100], got {self.jpeg_quality}")


@dataclass(frozen=True)
class RunInfo:
    """What the metadata says about the run: scenario, seed, agents and the preset."""

    scenario: str
    seed: int
    agents: int | None
    preset: Preset


def _version(distribution: str) -> str:
    try:
        return metadata.version(distribution)
    except metadata.PackageNotFoundError:
        return "unknown"


def run_metadata(info: RunInfo, options: RecordOptions) -> dict[str, str]:
    """The `isp_studio.run` metadata record (every value a string, as MCAP wants)."""
    return {
        "schema_version": str(layout.SCHEMA_VERSION),
        "scenario": info.scenario,
        "seed": str(info.seed),
        "agents": "" if info.agents is None else str(info.agents),
        "preset": info.preset.name,
        "channels": ",".join(sorted(group.value for group in options.groups)),
        "display_hz": repr(options.display_hz),
        "view_step": str(options.view_step),
        "isp_studio_version": _version("isp-studio"),
        "numpy_version": np.__version__,
        "opencv_version": cv2.__version__,
        "foxglove_sdk_version": _version("foxglove-sdk"),
        "python_version": platform.python_version(),
        "recorded_at_utc": datetime.now(UTC).isoformat(timespec="seconds"),
    }


def _spans(span: np.ndarray | None) -> list[tuple[float, float] | None] | None:
    """`Frame.column_span_px` as the message holds it: a pair per column, None for NaN."""
    if span is None:
        return None
    return [None if top != top else (top, bottom) for top, bottom in span.tolist()]


def _nanoseconds(t_s: float) -> int:
    return round(t_s * 1e9)


def _stamp(t_s: float) -> Timestamp:
    ns = _nanoseconds(t_s)
    return Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


def _yaw(yaw_rad: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(yaw_rad / 2), w=math.cos(yaw_rad / 2))


def _rgba(rgb: np.ndarray, alpha: float = 1.0) -> Color:
    return Color(r=rgb[0] / 255.0, g=rgb[1] / 255.0, b=rgb[2] / 255.0, a=alpha)


def _pose(x_m: float, y_m: float, z_m: float, yaw_rad: float = 0.0) -> Pose:
    return Pose(position=Vector3(x=x_m, y=y_m, z=z_m), orientation=_yaw(yaw_rad))


def _upright_cylinder(
    x_m: float, y_m: float, radius_m: float, height_m: float, color: Color, yaw_rad: float = 0.0
) -> CylinderPrimitive:
    """A cylinder standing on the ground at (x, y)."""
    return CylinderPrimitive(
        pose=_pose(x_m, y_m, height_m / 2, yaw_rad),
        size=Vector3(x=2 * radius_m, y=2 * radius_m, z=height_m),
        bottom_scale=1.0,
        top_scale=1.0,
        color=color,
    )


#: Height [m] the ego and the goal are drawn with (the world is 2-D; only obstacles have one).
EGO_DRAW_HEIGHT_M = 1.0
GOAL_DRAW_HEIGHT_M = 0.05
TRAIL_RGB = np.array([40, 200, 255])
GOAL_RGB = np.array([60, 230, 90])
EGO_RGB = np.array([235, 235, 235])


def scene_update(snapshot: WorldSnapshot, palette: np.ndarray) -> SceneUpdate:
    """The world as foxglove entities in the `world` frame: ego, obstacles, agents, goal, trail.

    Objects take the colour of their label in the camera's label view (`palette`, indexed by
    label id; ids beyond it are grey).
    """
    t = _stamp(snapshot.t_s)

    colours: dict[int, Color] = {}

    def colour(label: int) -> Color:
        if label not in colours:
            rgb = palette[label] if label < palette.shape[0] else np.array([128, 128, 128])
            colours[label] = _rgba(rgb)
        return colours[label]

    def entity(entity_id: str, **primitives: Any) -> SceneEntity:
        return SceneEntity(timestamp=t, frame_id=layout.WORLD_FRAME, id=entity_id, **primitives)

    cubes: dict[bool, list[CubePrimitive]] = {False: [], True: []}
    cylinders: dict[bool, list[CylinderPrimitive]] = {False: [], True: []}
    for (x, y), (length, width), angle, height, label, agent in zip(
        snapshot.box_centers_xy,
        snapshot.box_sizes_m,
        snapshot.box_angles_rad,
        snapshot.box_heights_m,
        snapshot.box_labels,
        snapshot.box_is_agent,
        strict=True,
    ):
        cubes[bool(agent)].append(
            CubePrimitive(
                pose=_pose(x, y, height / 2, angle),
                size=Vector3(x=length, y=width, z=height),
                color=colour(int(label)),
            )
        )
    for (a, b), thickness, height, label in zip(
        snapshot.wall_endpoints_xy,
        snapshot.wall_thickness_m,
        snapshot.wall_heights_m,
        snapshot.wall_labels,
        strict=True,
    ):
        (ax, ay), (bx, by) = a, b
        cubes[False].append(
            CubePrimitive(
                pose=_pose((ax + bx) / 2, (ay + by) / 2, height / 2, math.atan2(by - ay, bx - ax)),
                size=Vector3(x=math.hypot(bx - ax, by - ay), y=thickness, z=height),
                color=colour(int(label)),
            )
        )
    for (x, y), radius, height, label, agent in zip(
        snapshot.circle_centers_xy,
        snapshot.circle_radii_m,
        snapshot.circle_heights_m,
        snapshot.circle_labels,
        snapshot.circle_is_agent,
        strict=True,
    ):
        cylinders[bool(agent)].append(_upright_cylinder(x, y, radius, height, colour(int(label))))
    ex, ey, heading = snapshot.ego_pose
    r = snapshot.ego_radius_m
    gx, gy, gr = snapshot.goal
    entities = [
        entity(
            "ego",
            cylinders=[_upright_cylinder(ex, ey, r, EGO_DRAW_HEIGHT_M, _rgba(EGO_RGB), heading)],
        ),
        entity("obstacles", cubes=cubes[False], cylinders=cylinders[False]),
        entity("agents", cubes=cubes[True], cylinders=cylinders[True]),
        entity(
            "goal",
            cylinders=[_upright_cylinder(gx, gy, gr, GOAL_DRAW_HEIGHT_M, _rgba(GOAL_RGB, 0.5))],
        ),
        entity(
            "trail",
            lines=[
                LinePrimitive(
                    pose=_pose(0.0, 0.0, 0.02),
                    thickness=2.0,
                    scale_invariant=True,
                    points=[Point3(x=x, y=y, z=0.0) for x, y in snapshot.trail_xy],
                    color=_rgba(TRAIL_RGB),
                )
            ]
            if len(snapshot.trail_xy) >= 2
            else [],
        ),
    ]
    return SceneUpdate(entities=entities)


def frame_transforms(snapshot: WorldSnapshot, mount_height_m: float) -> FrameTransforms:
    """world → ego (the ego's pose) and ego → camera (the mount height, looking along x)."""
    t = _stamp(snapshot.t_s)
    x, y, heading = snapshot.ego_pose
    return FrameTransforms(
        transforms=[
            FrameTransform(
                timestamp=t,
                parent_frame_id=layout.WORLD_FRAME,
                child_frame_id=layout.EGO_FRAME,
                translation=Vector3(x=x, y=y, z=0.0),
                rotation=_yaw(heading),
            ),
            FrameTransform(
                timestamp=t,
                parent_frame_id=layout.EGO_FRAME,
                child_frame_id=layout.CAMERA_FRAME,
                translation=Vector3(x=0.0, y=0.0, z=mount_height_m),
                rotation=_yaw(0.0),
            ),
        ]
    )


def view_images(tick: Tick, step: int = 1) -> dict[Topic, np.ndarray]:
    """The τ, hard field and F* views of `tick` as RGB images, coloured as the studio does.

    Args:
        tick: the tick to draw.
        step: keep every `step`-th row and column (nearest neighbour: a label image keeps its
            values); 2 draws a 640×480 camera's views at 320×240, a quarter of the cost.
    """
    labels = tick.frame.labels[::step, ::step]
    out = tick.output
    tau = render.gather(render.tau_colors(out.tau_s), labels)
    hard_colors, _ = render.table_colors(render.symlog(out.hard_potential), render.POTENTIAL_LUT)
    hard = render.gather(hard_colors, labels)
    field = (
        out.hard_field.potential[::step, ::step]
        if out.hard_field is not None
        else render.gather_values(out.hard_potential, labels)
    )
    bias = (out.decision.guidance_bias + out.decision.control_set_bias).astype(np.float32)
    combined, _ = render.scalar_image(
        render.symlog(field + bias[None, ::step]), render.POTENTIAL_LUT
    )

    def scaled(column: int) -> int:
        return column // step if column >= 0 else -1

    band = out.band
    render.draw_overlay(
        combined,
        band=slice(band.start // step, max(band.start // step + 1, -(-band.stop // step))),
        chosen_column=scaled(tick.command.column),
        desired_column=scaled(tick.command.desired_column),
    )
    return {Topic.TAU: tau, Topic.HARD_FIELD: hard, Topic.COMBINED: combined}


def profiles_message(index: int, tick: Tick) -> layout.ProfilesMessage:
    """The per-column profiles of `tick` (−inf becomes null when encoded)."""
    cs, decision = tick.output.control_set, tick.output.decision
    return layout.ProfilesMessage(
        frame=index,
        t_s=tick.frame.t_s,
        band_start_row=tick.output.band.start,
        band_stop_row=tick.output.band.stop,
        band_potential=cs.band_potential.tolist(),
        band_rate=cs.band_rate.tolist(),
        eroded_potential=cs.eroded_potential.tolist(),
        eroded_rate=cs.eroded_rate.tolist(),
        a_max=cs.a_max.tolist(),
        guidance_bias=decision.guidance_bias.tolist(),
        control_set_bias=decision.control_set_bias.tolist(),
        h_profile=decision.h_profile.tolist(),
    )


class Recorder:
    """One MCAP recording of one run.

    Args:
        path: the file to write; an existing file is refused unless `overwrite`.
        info: scenario, seed, agents and the preset, for the metadata and the attachment.
        options: which channels and how often.
        overwrite: replace an existing file.
        stderr: where the one line about a failed recording goes.

    Raises:
        RecordingError: the file cannot be created (its folder is missing, it exists, ...).
    """

    def __init__(
        self,
        path: str | Path,
        info: RunInfo,
        options: RecordOptions | None = None,
        *,
        overwrite: bool = False,
        stderr: TextIO | None = None,
    ) -> None:
        self.path = Path(path)
        self.options = options if options is not None else RecordOptions()
        self.frames = 0
        #: Why the recording stopped early (None while it is fine).
        self.error: str | None = None
        self._stderr = stderr
        self._context = foxglove.Context()
        try:
            self._writer: Any = foxglove.open_mcap(
                self.path,
                allow_overwrite=overwrite,
                context=self._context,
                # Compression runs inline in the tick: on a 2-core machine a compression
                # thread would compete with the simulation anyway, and the cost stays visible.
                writer_options=MCAPWriteOptions(compression_threads=0),
            )
        except FileExistsError:
            raise RecordingError(
                f"{self.path}: exists (remove it or record to another name)"
            ) from None
        except OSError as err:
            raise RecordingError(f"{self.path}: cannot be created: {err.strerror or err}") from None
        self._groups = self.options.groups
        self._palette = render.label_palette(256)
        self._display_period_s = 1.0 / self.options.display_hz
        self._next_display_s = -math.inf
        self._last_params: Params | None = None
        self._last_flush = time.monotonic()
        self._channels = self._open_channels()
        try:
            self._writer.write_metadata(layout.METADATA_RUN, run_metadata(info, self.options))
            now = time.time_ns()
            self._writer.attach(
                log_time=0,
                create_time=now,
                name=layout.PRESET_ATTACHMENT,
                media_type=layout.PRESET_MEDIA_TYPE,
                data=dump_preset(info.preset).encode("utf-8"),
            )
        except Exception as err:  # the SDK reports I/O errors as RuntimeError
            self._fail(err)

    @property
    def active(self) -> bool:
        """Still recording: neither closed nor stopped by an error."""
        return self._writer is not None

    def _open_channels(self) -> dict[Topic, Any]:
        ctx = self._context
        channels: dict[Topic, Any] = {}
        for topic in layout.topics_for(self._groups):
            if topic in layout.JSON_CHANNELS:
                name, struct = layout.JSON_CHANNELS[topic]
                schema = foxglove.Schema(
                    name=name, encoding="jsonschema", data=layout.json_schema(struct)
                )
                channels[topic] = foxglove.Channel(
                    topic, schema=schema, message_encoding="json", context=ctx
                )
            elif layout.FOXGLOVE_SCHEMAS[topic] == "foxglove.RawImage":
                channels[topic] = RawImageChannel(topic, context=ctx)
            elif layout.FOXGLOVE_SCHEMAS[topic] == "foxglove.CompressedImage":
                channels[topic] = CompressedImageChannel(topic, context=ctx)
            elif topic is Topic.SCENE:
                channels[topic] = SceneUpdateChannel(topic, context=ctx)
            else:
                channels[topic] = FrameTransformsChannel(topic, context=ctx)
        return channels

    def record(self, session: Session, tick: Tick) -> None:
        """Write `tick`, the one `session` has just run; never raises.

        The parameter snapshot is `session.params` (the one the tick used: the owner of the
        session replaces it only between ticks); the world and the metrics are read from the
        session after the tick, and only on the frames the display channels are due.
        """
        if self._writer is None:
            return
        try:
            self._record(session, tick)
            self.frames += 1
            now = time.monotonic()
            if self.frames == 1 or now - self._last_flush >= self.options.flush_period_s:
                self._writer.flush()
                self._last_flush = now
        except Exception as err:  # the SDK reports I/O errors as RuntimeError
            self._fail(err)

    def _log_json(self, topic: Topic, message: msgspec.Struct, log_time: int) -> None:
        self._channels[topic].log(msgspec.json.encode(message), log_time=log_time)

    def _log_image(
        self, topic: Topic, image: np.ndarray, dtype: type, encoding: str, log_time: int
    ) -> None:
        """Log a single-channel image as a foxglove.RawImage (little-endian, rows packed)."""
        pixels = np.ascontiguousarray(image, dtype=np.dtype(dtype).newbyteorder("<"))
        height, width = pixels.shape
        self._channels[topic].log(
            RawImage(
                timestamp=_stamp(log_time / 1e9),
                frame_id=layout.CAMERA_FRAME,
                width=width,
                height=height,
                encoding=encoding,
                step=pixels.itemsize * width,
                data=pixels.tobytes(),
            ),
            log_time=log_time,
        )

    def _record(self, session: Session, tick: Tick) -> None:
        frame, command, index = tick.frame, tick.command, self.frames
        log_time = _nanoseconds(frame.t_s)
        stamp = _stamp(frame.t_s)
        self._log_image(Topic.LABELS, frame.labels, np.uint16, layout.LABELS_ENCODING, log_time)
        camera = layout.message(
            layout.CameraFrame, frame, frame=index, column_span_px=_spans(frame.column_span_px)
        )
        self._log_json(Topic.FRAME, camera, log_time)
        self._log_json(
            Topic.COMMAND,
            layout.message(layout.CommandMessage, command, frame=index, t_s=frame.t_s),
            log_time,
        )
        params = session.params
        if params is not self._last_params and params != self._last_params:
            self._log_json(
                Topic.PARAMS,
                layout.ParamsMessage(frame=index, t_s=frame.t_s, params=params.to_dict()),
                log_time,
            )
        self._last_params = params
        if Group.DEPTH in self._groups:
            self._log_image(Topic.DEPTH, frame.depth_m, np.float32, layout.DEPTH_ENCODING, log_time)
        if frame.t_s + 1e-9 < self._next_display_s:
            return
        # Display frames sit on a fixed grid of simulated time from the first frame on, so
        # they do not drift when the period is not a multiple of dt; a jump in time (a gap in
        # a camera's frames) restarts the grid.
        self._next_display_s += self._display_period_s
        if self._next_display_s <= frame.t_s + 1e-9:
            self._next_display_s = frame.t_s + self._display_period_s
        self._record_display(session, index, tick, log_time, stamp)

    def _record_display(
        self, session: Session, index: int, tick: Tick, log_time: int, stamp: Timestamp
    ) -> None:
        groups = self._groups
        if Group.VIEWS in groups:
            count = tick.output.tau_s.shape[0]
            if count > self._palette.shape[0]:
                self._palette = render.label_palette(max(count, 2 * self._palette.shape[0]))
            quality = [cv2.IMWRITE_JPEG_QUALITY, self.options.jpeg_quality]
            for topic, rgb in view_images(tick, self.options.view_step).items():
                ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), quality)
                if not ok:
                    raise RuntimeError(f"JPEG encoding of {topic} failed")
                self._channels[topic].log(
                    CompressedImage(
                        timestamp=stamp,
                        frame_id=layout.CAMERA_FRAME,
                        data=jpeg.tobytes(),
                        format="jpeg",
                    ),
                    log_time=log_time,
                )
        if Group.PROFILES in groups:
            self._log_json(Topic.PROFILES, profiles_message(index, tick), log_time)
        if Group.METRICS in groups:
            metrics = tick.metrics or session.metrics.to_dict()
            message = layout.MetricsMessage(frame=index, t_s=tick.frame.t_s, **metrics)
            self._log_json(Topic.METRICS, message, log_time)
        if Group.WORLD in groups:
            # The world after the tick, stamped with its own (later) time.
            snapshot = session.world.snapshot()
            scene_time = _nanoseconds(snapshot.t_s)
            self._channels[Topic.SCENE].log(
                scene_update(snapshot, self._palette), log_time=scene_time
            )
            self._channels[Topic.TRANSFORMS].log(
                frame_transforms(snapshot, session.params.camera.mount_height_m),
                log_time=scene_time,
            )

    def _fail(self, err: BaseException) -> None:
        """Stop recording after `err`: close what can be closed, say so once."""
        writer, self._writer = self._writer, None
        if writer is not None:
            # Close explicitly: a writer that failed and is left to the garbage collector
            # retries its close at interpreter exit and aborts the process there.
            try:
                writer.close()
            except Exception:  # the same I/O error again; it is reported below
                pass
        self._report(err, f"stopped after {self.frames} frames")

    def _report(self, err: BaseException, what: str) -> None:
        self.error = str(err) or type(err).__name__
        stream = self._stderr if self._stderr is not None else sys.stderr
        print(
            f"isp-studio: recording to {self.path} {what} ({self.error}); the run goes on",
            file=stream,
            flush=True,
        )

    def close(self) -> None:
        """Finish the file (summary and footer); safe to call twice, never raises."""
        writer, self._writer = self._writer, None
        if writer is None:
            return
        try:
            writer.close()
        except Exception as err:  # the SDK reports I/O errors as RuntimeError
            self._report(err, "could not be finished")

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
