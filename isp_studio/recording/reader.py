"""Read a recording back: its metadata, its preset and its frames, ready for the pipeline.

`read_recording(path)` reads the file front to back with `mcap`'s non-seeking stream reader, so
a file cut short (a run killed before the recording was closed) is still readable up to its last
flushed chunk when `partial=True`; by default a truncated file is refused, like a file that is
not MCAP or holds another schema version. Every refusal is one `RecordingError` naming the file.

What a frame needs (the replay core, docs/recording.md): a `/camera/labels` image and a
`/camera/frame` message with the same log time. `/decision/command` (what was decided) and
`/decision/params` (the parameter snapshot from that frame on) are read when present: a
recording made by another tool from a real camera may hold only the labels and the frames.

Label images are kept zstd-compressed in memory (a label image is mostly runs of equal values:
640×480 compresses from 600 KB to a few KB), so a long recording fits.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import zstandard
from mcap.exceptions import EndOfFile, McapError, RecordLengthLimitExceeded
from mcap.records import Attachment, Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap_protobuf.decoder import DecoderFactory

from ..isp.control import Command
from ..isp.frame import Frame
from ..isp.params import ParamError, Params, from_nested
from . import layout
from .layout import Topic
from .writer import RecordingError

#: The first bytes of every MCAP file.
MCAP_MAGIC = b"\x89MCAP0\r\n"

#: Refuse records larger than this [bytes]: a corrupt length field must not allocate gigabytes.
RECORD_SIZE_LIMIT = 256 * 2**20

_ZSTD_LEVEL = 1


@dataclass(frozen=True)
class RecordedFrame:
    """One recorded camera frame and, when recorded, what was decided on it.

    Attributes:
        index: 0 for the first frame of the recording.
        log_time_ns: the MCAP log time (simulation time in nanoseconds).
        camera: the frame's odometry, guidance and timing.
        labels_zstd: the label image, zstd-compressed (`labels()` decodes it).
        shape: (H, W) of the label image.
        command: the recorded command, None if the recording has none for this frame.
        params: the parameter snapshot in force at this frame, None if none was recorded.
    """

    index: int
    log_time_ns: int
    camera: layout.CameraFrame
    labels_zstd: bytes
    shape: tuple[int, int]
    command: Command | None
    params: Params | None

    def labels(self) -> np.ndarray:
        """The (H, W) uint16 label image."""
        raw = zstandard.ZstdDecompressor().decompress(self.labels_zstd)
        return np.frombuffer(raw, dtype=np.uint16).reshape(self.shape)

    def frame(self) -> Frame:
        """The pipeline's input for this frame (no depth: the pipeline does not read it)."""
        camera = self.camera
        labels = self.labels()
        # Every camera field but the index is a Frame field of the same name.
        fields = {name: getattr(camera, name) for name in camera.__struct_fields__[1:]}
        if camera.column_span_px is not None:
            fields["column_span_px"] = np.array(
                [(math.nan, math.nan) if pair is None else pair for pair in camera.column_span_px],
                dtype=np.float64,
            ).reshape(-1, 2)
        return Frame(labels, np.full(labels.shape, np.inf, dtype=np.float32), **fields)


@dataclass(frozen=True)
class Recording:
    """A recording read into memory.

    Attributes:
        path: the file.
        metadata: the `isp_studio.run` metadata record (strings).
        preset_yaml: the attached preset file, or None.
        frames: the complete frames, in log-time order.
        topics: every topic in the file, with its schema name.
        message_counts: messages per topic.
        truncated: the file ended before its footer (read with `partial=True`).
    """

    path: Path
    metadata: dict[str, str]
    preset_yaml: str | None
    frames: tuple[RecordedFrame, ...]
    topics: dict[str, str]
    message_counts: dict[str, int]
    truncated: bool

    @property
    def scenario(self) -> str:
        return self.metadata.get("scenario", "")

    @property
    def preset_name(self) -> str:
        return self.metadata.get("preset", "")


_COMMAND_DECODER = msgspec.json.Decoder(layout.CommandMessage)
_FRAME_DECODER = msgspec.json.Decoder(layout.CameraFrame)
_PARAMS_DECODER = msgspec.json.Decoder(layout.ParamsMessage)


def _records(path: Path) -> Iterator[Any]:
    """The records of `path` in file order; raises RecordingError for a file that is not MCAP.

    A file that ends early stops the iteration with EndOfFile (handled by the caller).
    """
    try:
        stream = path.open("rb")
    except FileNotFoundError:
        raise RecordingError(f"{path}: no such file") from None
    except OSError as err:
        raise RecordingError(f"{path}: cannot be read: {err.strerror or err}") from None
    with stream:
        magic = stream.read(len(MCAP_MAGIC))
        if magic != MCAP_MAGIC:
            empty = " (the file is empty)" if not magic else ""
            raise RecordingError(f"{path}: not an MCAP file{empty}")
        reader = StreamReader(stream, skip_magic=True, record_size_limit=RECORD_SIZE_LIMIT)
        yield from reader.records


def _command(message: layout.CommandMessage) -> Command:
    fields = ("steer_rad", "accel", "column", "desired_column", "blocked", "braking_adequate")
    return Command(**{name: getattr(message, name) for name in fields})


def _labels(path: Path, image: Any, log_time_ns: int) -> tuple[bytes, tuple[int, int]]:
    """Check a decoded foxglove.RawImage of labels and compress its pixels."""
    where = f"{path}: {Topic.LABELS} at {log_time_ns} ns"
    if image.encoding != layout.LABELS_ENCODING:
        raise RecordingError(f"{where}: encoding {image.encoding!r}, expected 'mono16'")
    width, height, step = int(image.width), int(image.height), int(image.step)
    if width < 1 or height < 1 or step != 2 * width or len(image.data) != step * height:
        raise RecordingError(
            f"{where}: {width}×{height} with step {step} does not match {len(image.data)} bytes"
        )
    data = bytes(image.data)
    return zstandard.ZstdCompressor(level=_ZSTD_LEVEL).compress(data), (height, width)


def read_recording(path: str | Path, *, partial: bool = False) -> Recording:
    """Read `path` into a Recording.

    Args:
        path: an MCAP file written by `Recorder` (or laid out as docs/recording.md says).
        partial: accept a file that ends before its footer (a run killed while recording)
            and return the frames up to the last complete chunk.

    Raises:
        RecordingError: one line naming the file: missing, not MCAP, truncated (unless
            `partial`), another schema version, no frames, or a message that does not decode.
    """
    path = Path(path)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    metadata: dict[str, str] | None = None
    preset_yaml: str | None = None
    counts: dict[str, int] = {}
    labels_at: dict[int, tuple[bytes, tuple[int, int]]] = {}
    camera_at: dict[int, layout.CameraFrame] = {}
    command_at: dict[int, Command] = {}
    params_at: dict[int, Params] = {}
    decoders: dict[int, Any] = {}
    factory = DecoderFactory()
    complete = False
    try:
        for record in _records(path):
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Metadata) and record.name == layout.METADATA_RUN:
                metadata = dict(record.metadata)
                _check_version(path, metadata)
            elif isinstance(record, Attachment) and record.name == layout.PRESET_ATTACHMENT:
                preset_yaml = bytes(record.data).decode("utf-8", errors="replace")
            elif isinstance(record, Footer):
                complete = True
            elif isinstance(record, Message):
                channel = channels.get(record.channel_id)
                if channel is None:
                    raise RecordingError(
                        f"{path}: message on channel {record.channel_id}, never declared"
                    )
                topic = channel.topic
                counts[topic] = counts.get(topic, 0) + 1
                t = record.log_time
                if topic == Topic.LABELS:
                    decoder = decoders.get(channel.id)
                    if decoder is None:
                        decoder = factory.decoder_for(
                            channel.message_encoding, schemas.get(channel.schema_id)
                        )
                        if decoder is None:
                            raise RecordingError(
                                f"{path}: {topic} is not a protobuf foxglove.RawImage"
                            )
                        decoders[channel.id] = decoder
                    labels_at[t] = _labels(path, decoder(record.data), t)
                elif topic == Topic.FRAME:
                    camera_at[t] = _decode(path, topic, t, _FRAME_DECODER, record.data)
                elif topic == Topic.COMMAND:
                    command_at[t] = _command(_decode(path, topic, t, _COMMAND_DECODER, record.data))
                elif topic == Topic.PARAMS:
                    message = _decode(path, topic, t, _PARAMS_DECODER, record.data)
                    try:
                        params_at[t] = from_nested(message.params)
                    except (ParamError, TypeError) as err:
                        raise RecordingError(f"{path}: {topic} at {t} ns: {err}") from None
    except (EndOfFile, RecordLengthLimitExceeded):
        # The SDK writes a chunk's length when the chunk is finished: the chunk being written
        # when the process died still holds the placeholder length 2**64 - 1, beyond any limit.
        complete = False
    except McapError as err:
        raise RecordingError(f"{path}: not a readable MCAP file ({err})") from None
    if metadata is None:
        raise RecordingError(
            f"{path}: not an isp-studio recording (no '{layout.METADATA_RUN}' metadata)"
        )
    times = sorted(set(labels_at) & set(camera_at))
    if not complete and not partial:
        raise RecordingError(
            f"{path}: truncated after {len(times)} complete frames (the recording was not "
            "closed; read it with --partial)"
        )
    if not times:
        raise RecordingError(
            f"{path}: holds no frame (a {Topic.LABELS} image with a {Topic.FRAME} message)"
        )
    frames = []
    latched: Params | None = None
    params_times = sorted(params_at)
    next_params = 0
    for index, t in enumerate(times):
        while next_params < len(params_times) and params_times[next_params] <= t:
            latched = params_at[params_times[next_params]]
            next_params += 1
        data, shape = labels_at[t]
        spans = camera_at[t].column_span_px
        if spans is not None and len(spans) != shape[1]:
            raise RecordingError(
                f"{path}: {Topic.FRAME} at {t} ns: column_span_px must hold one pair per image "
                f"column ({shape[1]}), got {len(spans)}"
            )
        frames.append(
            RecordedFrame(
                index=index,
                log_time_ns=t,
                camera=camera_at[t],
                labels_zstd=data,
                shape=shape,
                command=command_at.get(t),
                params=latched,
            )
        )
    topics = {
        channel.topic: schemas[channel.schema_id].name if channel.schema_id in schemas else ""
        for channel in channels.values()
    }
    return Recording(
        path=path,
        metadata=metadata,
        preset_yaml=preset_yaml,
        frames=tuple(frames),
        topics=topics,
        message_counts=counts,
        truncated=not complete,
    )


def _decode(path: Path, topic: str, t: int, decoder: msgspec.json.Decoder, data: bytes) -> Any:
    try:
        message = decoder.decode(data)
    except msgspec.DecodeError as err:
        raise RecordingError(f"{path}: {topic} at {t} ns: {err}") from None
    if not math.isfinite(message.t_s):
        raise RecordingError(f"{path}: {topic} at {t} ns: t_s must be finite")
    if isinstance(message, layout.CameraFrame) and not (
        math.isfinite(message.dt_s) and message.dt_s > 0
    ):
        raise RecordingError(f"{path}: {topic} at {t} ns: dt_s must be finite and > 0")
    return message


def _check_version(path: Path, metadata: dict[str, str]) -> None:
    version = metadata.get("schema_version")
    if version != str(layout.SCHEMA_VERSION):
        raise RecordingError(
            f"{path}: recording schema version {version!r}; this isp-studio reads version "
            f"{layout.SCHEMA_VERSION}"
        )
