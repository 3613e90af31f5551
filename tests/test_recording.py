"""Recordings: read back with the `mcap` reader, replayed open loop, killed, refused when bad.

Every recording here is a real MCAP file written by the foxglove SDK and read by `mcap`; the
camera is 160×120 so that a few seconds of head_on take well under a second.
"""

from __future__ import annotations

import io
import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import cv2
import foxglove
import msgspec
import numpy as np
import pytest
from foxglove.channels import RawImageChannel
from foxglove.messages import RawImage
from google.protobuf.descriptor_pb2 import FileDescriptorSet
from mcap.exceptions import EndOfFile, RecordLengthLimitExceeded
from mcap.reader import make_reader
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader
from mcap_protobuf.decoder import DecoderFactory

from isp_studio.cli import main
from isp_studio.isp.params import Params
from isp_studio.preset import Preset, dump_preset, preset_from_text
from isp_studio.recording import layout
from isp_studio.recording.layout import Group, Topic
from isp_studio.recording.reader import read_recording
from isp_studio.recording.replay import Replay
from isp_studio.recording.writer import Recorder, RecordingError, RecordOptions, RunInfo
from isp_studio.runtime import METRIC_KEYS, Session

WIDTH, HEIGHT = 160, 120
DURATION_S = 3.0
SMALL = Params().replace("camera.width_px", WIDTH).replace("camera.height_px", HEIGHT)
SMALL_PRESET = Preset(name="small", params=SMALL)
ALL_GROUPS = frozenset(Group)


def record(
    path: Path,
    *,
    groups=ALL_GROUPS,
    duration_s=DURATION_S,
    view_step=2,
    display_hz=RecordOptions.display_hz,
    **kwargs,
) -> Session:
    session = Session(SMALL, "head_on", 0, preset="small")
    info = RunInfo(scenario="head_on", seed=0, agents=None, preset=SMALL_PRESET)
    options = RecordOptions(groups=groups, view_step=view_step, display_hz=display_hz)
    with Recorder(path, info, options, **kwargs) as recorder:
        while session.metrics.sim_time_s < duration_s - 1e-9:
            recorder.record(session, session.tick())
    assert recorder.error is None
    return session


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> tuple[Path, Session]:
    path = tmp_path_factory.mktemp("recording") / "head_on.mcap"
    return path, record(path)


def no_constants(token: str):
    raise AssertionError(f"JSON holds {token}, which is not JSON")


def test_a_recorded_head_on_run_reads_back_with_the_mcap_reader(recorded):
    path, session = recorded
    frames = session.metrics.frames
    with path.open("rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        schemas = {schema.name for schema in summary.schemas.values()}
        topics = {
            channel.topic: summary.schemas[channel.schema_id].name
            for channel in summary.channels.values()
        }
        counts: dict[str, int] = {}
        for _, channel, message in reader.iter_messages(topics=list(layout.JSON_CHANNELS)):
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            body = json.loads(message.data, parse_constant=no_constants)
            assert body["t_s"] * 1e9 == pytest.approx(message.log_time, abs=1)
            assert body["frame"] == counts[Topic.FRAME] - 1
        for _, channel, _, decoded in reader.iter_decoded_messages(
            topics=list(layout.FOXGLOVE_SCHEMAS)
        ):
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == Topic.LABELS:
                assert (decoded.width, decoded.height, decoded.encoding) == (
                    WIDTH,
                    HEIGHT,
                    "mono16",
                )
                assert len(decoded.data) == 2 * WIDTH * HEIGHT
            elif channel.topic == Topic.DEPTH:
                depth = np.frombuffer(decoded.data, dtype=np.float32)
                assert (decoded.width, decoded.height, depth.size) == (
                    WIDTH,
                    HEIGHT,
                    WIDTH * HEIGHT,
                )
            elif topics[channel.topic] == "foxglove.CompressedImage":
                image = cv2.imdecode(np.frombuffer(decoded.data, np.uint8), cv2.IMREAD_COLOR)
                # Views keep every other row and column by default (RecordOptions.view_step).
                assert image.shape == (HEIGHT // 2, WIDTH // 2, 3) and decoded.format == "jpeg"
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        attachments = {a.name: a.data for a in reader.iter_attachments()}

    declared = set(layout.JSON_CHANNELS.values())
    assert schemas == {name for name, _ in declared} | set(layout.FOXGLOVE_SCHEMAS.values())
    assert topics == {
        topic: layout.JSON_CHANNELS[topic][0]
        if topic in layout.JSON_CHANNELS
        else layout.FOXGLOVE_SCHEMAS[topic]
        for topic in Topic
    }
    assert frames == round(DURATION_S * 30)
    for topic in (Topic.LABELS, Topic.FRAME, Topic.COMMAND, Topic.DEPTH):
        assert counts[topic] == frames, topic
    assert counts[Topic.PARAMS] == 1  # written when the snapshot changes: once here
    display = math.ceil(frames / 6)  # 5 Hz of a 30 Hz camera
    for group in (Group.VIEWS, Group.PROFILES, Group.METRICS, Group.WORLD):
        for topic in layout.GROUP_TOPICS[group]:
            assert counts[topic] == display, topic
    run = metadata[layout.METADATA_RUN]
    assert (run["schema_version"], run["scenario"], run["seed"], run["preset"]) == (
        "1",
        "head_on",
        "0",
        "small",
    )
    assert run["numpy_version"] == np.__version__ and run["foxglove_sdk_version"] != "unknown"
    assert preset_from_text(attachments[layout.PRESET_ATTACHMENT]).params == SMALL


#: Fields of the foxglove schemas (https://docs.foxglove.dev/docs/visualization/message-schemas).
FOXGLOVE_FIELDS = {
    "foxglove.RawImage": {"timestamp", "frame_id", "width", "height", "encoding", "step", "data"},
    "foxglove.CompressedImage": {"timestamp", "frame_id", "data", "format"},
    "foxglove.SceneUpdate": {"deletions", "entities"},
    "foxglove.FrameTransforms": {"transforms"},
}


def test_the_typed_channels_carry_the_foxglove_schema_definitions(recorded):
    path, _ = recorded
    with path.open("rb") as stream:
        summary = make_reader(stream).get_summary()
    checked = set()
    for schema in summary.schemas.values():
        if schema.encoding == "jsonschema":
            definition = json.loads(schema.data)
            assert definition["type"] == "object" and "$ref" not in definition, schema.name
            continue
        assert schema.encoding == "protobuf"
        files = FileDescriptorSet.FromString(schema.data)
        package, _, message = schema.name.partition(".")
        (descriptor,) = [
            m
            for f in files.file
            if f.package == package
            for m in f.message_type
            if m.name == message
        ]
        assert {field.name for field in descriptor.field} == FOXGLOVE_FIELDS[schema.name]
        checked.add(schema.name)
    assert checked == set(FOXGLOVE_FIELDS)


def test_timestamps_are_simulation_time_and_profiles_write_minus_inf_as_null(tmp_path):
    # Profiles of every frame: the car is first measured (τ = 0, blocked) in one frame only.
    path = tmp_path / "every_frame.mcap"
    record(path, groups=frozenset({Group.PROFILES}), duration_s=1.5, display_hz=30.0)
    times, profiles = [], []
    with path.open("rb") as stream:
        for _, channel, message in make_reader(stream).iter_messages(
            topics=[Topic.FRAME, Topic.PROFILES]
        ):
            if channel.topic == Topic.FRAME:
                times.append(message.log_time)
            else:
                profiles.append(msgspec.json.decode(message.data, type=layout.ProfilesMessage))
    assert times == [round(i / 30 * 1e9) for i in range(len(times))]
    assert all(len(p.band_potential) == WIDTH for p in profiles)
    assert len(profiles) == len(times) == 45
    # The agent drives into the band: some column of some frame is a hard constraint.
    assert any(value is None for p in profiles for value in p.eroded_potential)


def test_the_metrics_schema_has_every_run_json_key():
    fields = set(layout.MetricsMessage.__struct_fields__) - {"frame", "t_s"}
    assert fields == set(METRIC_KEYS)


def test_replay_with_the_recorded_parameters_differs_in_no_frame(recorded):
    path, session = recorded
    recording = read_recording(path)
    tally = Replay(recording).run()
    assert (tally.frames, tally.compared) == (session.metrics.frames, session.metrics.frames)
    assert tally.differing == [] and tally.accel_sq_sum == 0.0


def test_replay_with_alpha_changed_differs_and_names_the_frames(recorded):
    path, _ = recorded
    recording = read_recording(path)
    changed = Replay(recording, SMALL.replace("hard.alpha", SMALL.hard.alpha / 5))
    # α scales only finite potentials off the translation (C_h = translation − α·d^−β): a
    # frame without one decides the same with any α.
    scaled = []
    while not changed.done:
        result = changed.advance()
        potential = result.output.hard_potential
        if np.any(np.isfinite(potential) & (potential != SMALL.hard.translation)):
            scaled.append(result.index)
    tally = changed.tally
    recorded_commands = [frame.command for frame in recording.frames]
    expected = [
        i
        for i, (old, new) in enumerate(zip(recorded_commands, changed.commands, strict=True))
        if (old.column, old.blocked) != (new.column, new.blocked)
        or abs(old.accel - new.accel) > 1e-6
    ]
    assert tally.differing == expected and len(expected) > 0, expected
    assert set(expected) <= set(scaled) and len(scaled) < tally.frames, (scaled, expected)
    summary = tally.to_dict()
    assert summary["differing_frame_indices"] == expected
    assert summary["chosen_column_differs_frac"] > 0 or summary["accel_rms_diff"] > 0


def test_replay_command_prints_the_disagreement_as_json(recorded, tmp_path, capsys):
    path, _ = recorded
    preset = tmp_path / "alpha.yaml"
    preset.write_text(dump_preset(Preset("alpha", params=SMALL.replace("hard.alpha", 5.0))))
    assert main(["replay", str(path), "--json"]) == 0
    same = json.loads(capsys.readouterr().out)
    assert main(["replay", str(path), "--preset", str(preset), "--json"]) == 0
    other = json.loads(capsys.readouterr().out)
    assert same["frames"] == other["frames"] == round(DURATION_S * 30)
    for key in ("chosen_column_differs_frac", "accel_rms_diff", "blocked_differs_frac"):
        assert same[key] == 0.0
    assert other["differing_frames"] > 0 and other["preset"] == "alpha"


def test_a_full_disk_stops_the_recording_once_and_the_run_goes_on():
    err = io.StringIO()
    session = Session(SMALL, "head_on", 0)
    info = RunInfo(scenario="head_on", seed=0, agents=None, preset=SMALL_PRESET)
    # /dev/full fails every write with ENOSPC, as a full disk does.
    with Recorder("/dev/full", info, overwrite=True, stderr=err) as recorder:
        for _ in range(40):
            recorder.record(session, session.tick())
    assert session.metrics.frames == 40 and not recorder.active
    lines = err.getvalue().splitlines()
    assert len(lines) == 1 and "/dev/full" in lines[0] and "the run goes on" in lines[0], lines


def test_run_record_on_a_full_disk_still_prints_the_metrics(tmp_path, capsys):
    preset = tmp_path / "small.yaml"
    preset.write_text(dump_preset(SMALL_PRESET))
    code = main(
        [
            "run",
            "--scenario",
            "head_on",
            "--preset",
            str(preset),
            "--duration-s",
            "1",
            "--record",
            "/dev/full",
            "--record-overwrite",
            "--json",
        ]
    )
    out, err = capsys.readouterr()
    assert code == 0 and json.loads(out)["frames"] == 30
    assert len(err.splitlines()) == 1 and "recording to /dev/full stopped" in err


@pytest.mark.parametrize("case", ["exists", "no folder", "bad group"])
def test_run_record_refuses_a_bad_target_before_running(tmp_path, capsys, case):
    target = tmp_path / "run.mcap"
    extra = []
    if case == "exists":
        target.write_bytes(b"keep me")
    elif case == "no folder":
        target = tmp_path / "missing" / "run.mcap"
    else:
        extra = ["--record-channels", "views,bogus"]
    code = main(
        ["run", "--scenario", "head_on", "--duration-s", "0.1", "--record", str(target), *extra]
    )
    out, err = capsys.readouterr()
    assert code == 2 and out == "" and len(err.splitlines()) == 1
    assert {"exists": "exists", "no folder": "cannot be created", "bad group": "bogus"}[case] in err
    if case == "exists":
        assert target.read_bytes() == b"keep me"


def _count_frames_streaming(path: Path) -> tuple[int, bool]:
    """Frames (a label image and its camera frame) readable with mcap's stream reader, and
    whether the file ended early."""
    topics: dict[int, str] = {}
    times: dict[str, set[int]] = {Topic.LABELS: set(), Topic.FRAME: set()}
    truncated = False
    with path.open("rb") as stream:
        try:
            for record in StreamReader(stream).records:
                if isinstance(record, Channel):
                    topics[record.id] = record.topic
                elif isinstance(record, Message) and topics[record.channel_id] in times:
                    times[topics[record.channel_id]].add(record.log_time)
        except (EndOfFile, RecordLengthLimitExceeded):  # the unfinished chunk's placeholder length
            truncated = True
    return len(times[Topic.LABELS] & times[Topic.FRAME]), truncated


def test_a_run_killed_while_recording_reads_back_up_to_the_last_flush(tmp_path, capsys):
    path = tmp_path / "killed.mcap"
    # The default 640×480 camera keeps the run going long enough to be killed mid-way.
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "isp_studio.cli",
            "run",
            "--scenario",
            "crowd",
            "--record",
            str(path),
            "--record-channels",
            "none",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        # Kill once the first flush and a periodic one (1 s later) are readable in the file.
        seen = 0
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and process.poll() is None:
            if path.exists():
                seen = max(seen, _count_frames_streaming(path)[0])
            if seen >= 2:
                break
            time.sleep(0.05)
        assert process.poll() is None, "the run ended before it could be killed"
        os.kill(process.pid, signal.SIGKILL)
    finally:
        process.wait(timeout=10)
    frames, truncated = _count_frames_streaming(path)
    assert truncated and frames >= seen >= 2  # what was flushed stays readable
    with pytest.raises(RecordingError, match="truncated after"):
        read_recording(path)
    recording = read_recording(path, partial=True)
    assert recording.truncated and len(recording.frames) == frames
    assert Replay(recording).run().differing == []
    assert main(["replay", str(path)]) == 2
    assert "--partial" in capsys.readouterr().err
    assert main(["replay", str(path), "--partial", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["frames"] == frames


def _other_version(path: Path) -> None:
    context = foxglove.Context()
    with foxglove.open_mcap(path, context=context) as writer:
        writer.write_metadata(layout.METADATA_RUN, {"schema_version": "2"})


@pytest.mark.parametrize(
    ("case", "message"),
    [
        ("text", "not an MCAP file"),
        ("empty", "not an MCAP file (the file is empty)"),
        ("missing", "no such file"),
        ("half", "truncated after"),
        ("version", "schema version '2'"),
        ("foreign", "not an isp-studio recording"),
    ],
)
def test_bad_recordings_are_refused_with_one_line_and_exit_2(
    recorded, tmp_path, capsys, case, message
):
    good, _ = recorded
    path = tmp_path / f"{case}.mcap"
    if case == "text":
        path.write_text("schema_version: 1\n")
    elif case == "empty":
        path.write_bytes(b"")
    elif case == "half":
        data = good.read_bytes()
        path.write_bytes(data[: len(data) // 2])
    elif case == "version":
        _other_version(path)
    elif case == "foreign":
        with foxglove.open_mcap(path, context=foxglove.Context()):
            pass
    with pytest.raises(RecordingError, match=re.escape(message)):
        read_recording(path)
    assert main(["replay", str(path)]) == 2
    out, err = capsys.readouterr()
    assert out == "" and len(err.splitlines()) == 1 and message in err and str(path) in err


def test_the_replay_core_is_recorded_with_every_optional_group_off(tmp_path):
    path = tmp_path / "core.mcap"
    session = record(path, groups=frozenset(), duration_s=1.0)
    recording = read_recording(path)
    assert set(recording.topics) == set(layout.CORE_TOPICS)
    assert len(recording.frames) == session.metrics.frames == 30
    assert Replay(recording).run().differing == []


def test_views_at_view_step_1_have_the_camera_size(tmp_path):
    path = tmp_path / "full.mcap"
    record(path, groups=frozenset({Group.VIEWS}), duration_s=0.1, view_step=1)
    with path.open("rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        shapes = {
            cv2.imdecode(np.frombuffer(decoded.data, np.uint8), cv2.IMREAD_COLOR).shape
            for _, _, _, decoded in reader.iter_decoded_messages(topics=[Topic.COMBINED])
        }
    assert shapes == {(HEIGHT, WIDTH, 3)}


def test_channel_groups_parse_and_name_what_is_unknown():
    assert layout.parse_groups("views, world") == {Group.VIEWS, Group.WORLD}
    assert layout.parse_groups("none") == frozenset()
    with pytest.raises(ValueError, match=r"'bogus'.*depth"):
        layout.parse_groups("views,bogus")


def write_camera_recording(path: Path, **frame_fields) -> np.ndarray:
    """A recording as another tool would make it, holding only what docs/recording.md asks:
    the metadata record, label images and camera frames with equal log times (no command, no
    parameters, no preset). `frame_fields` go into every camera frame. Returns the last labels."""
    context = foxglove.Context()
    labels_channel = RawImageChannel(Topic.LABELS, context=context)
    frame_channel = foxglove.Channel(
        Topic.FRAME,
        schema={"type": "object"},
        message_encoding="json",
        context=context,
    )
    labels = np.zeros((HEIGHT, WIDTH), dtype="<u2")
    with foxglove.open_mcap(path, context=context) as writer:
        writer.write_metadata(layout.METADATA_RUN, {"schema_version": "1"})
        for index in range(20):
            labels[40:80, 60 + index : 70 + 2 * index] = 1  # an object growing in view
            t_ns = index * 50_000_000  # a 20 Hz camera
            labels_channel.log(
                RawImage(
                    width=WIDTH,
                    height=HEIGHT,
                    encoding="mono16",
                    step=2 * WIDTH,
                    data=labels.tobytes(),
                ),
                log_time=t_ns,
            )
            frame = {
                "frame": index,
                "t_s": t_ns / 1e9,
                "dt_s": 0.05,
                "desired_bearing_rad": 0.0,
                "desired_accel": 0.5,
                "speed_mps": 2.0,
                "heading_rad": 0.0,
                **frame_fields,
            }
            frame_channel.log(json.dumps(frame).encode(), log_time=t_ns)
    return labels


def test_a_camera_recording_made_by_another_tool_replays(tmp_path, capsys):
    path = tmp_path / "camera.mcap"
    labels = write_camera_recording(path)
    recording = read_recording(path)
    assert len(recording.frames) == 20 and recording.preset_yaml is None
    assert np.array_equal(recording.frames[-1].labels(), labels)
    assert recording.frames[0].frame().column_span_px is None  # whole-pixel heights
    assert main(["replay", str(path), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert (result["frames"], result["compared_frames"]) == (20, 0)
    assert result["chosen_column_differs_frac"] is None and result["accel_rms_diff"] is None


def test_column_spans_of_the_wrong_width_are_refused_with_one_line(tmp_path, capsys):
    path = tmp_path / "spans.mcap"
    write_camera_recording(path, column_span_px=[[40.0, 80.0]] * (WIDTH - 1))
    assert main(["replay", str(path)]) == 2
    err = capsys.readouterr().err
    assert "spans.mcap" in err and "column_span_px" in err and f"({WIDTH})" in err
    assert len(err.strip().splitlines()) == 1


def test_the_column_spans_are_recorded_and_replay_needs_them(recorded):
    # The sub-pixel spans are part of the replay core: every frame holds one pair or null per
    # column, they read back as the live frames had them, and without them the replayed
    # heights, so τ and the commands, differ.
    path, _ = recorded
    recording = read_recording(path)
    first = recording.frames[0].frame().column_span_px
    assert first is not None and first.shape == (WIDTH, 2)
    assert all(len(f.camera.column_span_px) == WIDTH for f in recording.frames)
    stripped = replace(
        recording,
        frames=[
            replace(f, camera=msgspec.structs.replace(f.camera, column_span_px=None))
            for f in recording.frames
        ],
    )
    assert Replay(stripped).run().differing != []
