"""The studio's Record / Stop and replay, on a real viser server (160×120 camera, 4× speed)."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
from recorded_studio import FRAMES, make_studio
from waiting import wait_until

from isp_studio.cli import main
from isp_studio.panels import Play, Record
from isp_studio.recording.reader import read_recording
from isp_studio.recording.replay import Replay
from isp_studio.recording.source import PlayReplay, Seek, StepReplay
from isp_studio.server import Studio, quiet_websockets

quiet_websockets()


@pytest.fixture
def studio(tmp_path: Path) -> Iterator[Studio]:
    before = set(threading.enumerate())
    built, server = make_studio(tmp_path / "recordings")
    try:
        yield built
    finally:
        built.stop()
        server.stop()
    assert not built.replay.alive
    wait_until(lambda: set(threading.enumerate()) <= before, timeout_s=5.0)


def record_run(studio: Studio) -> Path:
    studio.post(Record(True))
    studio.post(Play(True))
    wait_until(lambda: studio.sim.status.recording_frames >= FRAMES)
    studio.post(Record(False))
    wait_until(lambda: studio.sim.status.recorded is not None)
    return Path(studio.sim.status.recorded)


def test_record_stop_open_scrub_and_see_the_comparison_change(studio: Studio) -> None:
    panel = studio.recording_panel.controls
    path = record_run(studio)
    frames = studio.sim.status.recording_frames
    assert path.parent == studio.recordings_dir and path.name.startswith("head_on-seed0-")
    # The name is shown, and the new file is offered for opening.
    wait_until(lambda: path.name in panel["record_status"].content)
    wait_until(lambda: panel["file"].value == path.name)
    recording = read_recording(path)
    assert len(recording.frames) == frames >= FRAMES
    assert Replay(recording).run().differing == []

    studio.recording_panel.open(path)
    wait_until(lambda: studio.replay.latest().path == str(path))
    wait_until(lambda: not studio.sim.status.playing)  # the live sim pauses for the replay
    panel["timeline"].value = frames - 1  # scrub to the end, as a browser's slider does
    wait_until(
        lambda: studio.replay.latest().index == frames - 1 and not studio.replay.latest().busy
    )
    view = studio.replay.latest()
    assert (view.differing, view.compared) == (0, frames)
    wait_until(lambda: f"differing frames: 0 of {frames}" in panel["compare"].content)
    assert panel["timeline"].max == frames - 1

    # A change of α re-decides every frame; the count is what a headless replay gives.
    studio.params_panel.controls["hard.alpha"].value = 5.0
    expected = Replay(recording, studio.params.get()).run()
    assert expected.differing, "α = 5 should change some decision of this run"
    wait_until(lambda: not studio.replay.latest().busy and studio.replay.latest().differing > 0)
    assert studio.replay.latest().differing == len(expected.differing)
    wait_until(
        lambda: (
            f"differing frames: {len(expected.differing)} of {frames}" in panel["compare"].content
        )
    )

    # Step and play move along the timeline; scrubbing back shows the running count so far.
    studio.replay.post(Seek(0))
    wait_until(lambda: studio.replay.latest().index == 0)
    studio.replay.post(StepReplay())
    wait_until(lambda: studio.replay.latest().index == 1)
    first = expected.differing[0]
    studio.replay.post(Seek(first))
    wait_until(lambda: studio.replay.latest().index == first)
    assert studio.replay.latest().differing == 1
    studio.replay.post(PlayReplay(True))
    wait_until(lambda: studio.replay.latest().index >= first + 5)
    studio.replay.post(PlayReplay(False))
    assert studio.display.errors == ()


def test_a_late_record_or_stop_press_keeps_the_file_it_found(studio: Studio) -> None:
    """Record and Stop recording are two buttons, one shown at a time, and each asks for its
    own state: a Record press that crossed the first keeps the file being written, and a Stop
    press after the file closed starts nothing (one button that flipped a flag started a new
    recording, and a new run, on such a press)."""
    controls = studio.recording_panel.controls
    controls["record"].value = True  # a press runs its callback, as a browser's does
    wait_until(lambda: studio.sim.status.recording is not None)
    path = studio.sim.status.recording
    wait_until(lambda: controls["stop_recording"].visible and not controls["record"].visible)
    studio.post(Play(True))
    wait_until(lambda: studio.sim.status.recording_frames >= 10)
    run = studio.sim.status.run_id
    controls["record"].value = True  # late: the page still showed Record
    wait_until(lambda: studio.sim.status.recording_frames >= 20)
    assert (studio.sim.status.recording, studio.sim.status.run_id) == (path, run)

    controls["stop_recording"].value = True
    wait_until(lambda: studio.sim.status.recorded == path)
    wait_until(lambda: controls["record"].visible and not controls["stop_recording"].visible)
    controls["stop_recording"].value = True  # late: the file is closed
    studio.post(Play(False))  # after it, in the sim's queue: when it shows, both were applied
    wait_until(lambda: not studio.sim.status.playing)
    status = studio.sim.status
    assert (status.recording, status.recorded, status.run_id) == (None, path, run)
    wait_until(lambda: f"saved `{Path(path).name}`" in controls["record_status"].content)
    assert len(read_recording(Path(path)).frames) == status.recording_frames >= 20


def test_a_bad_recording_is_refused_and_the_studio_keeps_its_replay(studio: Studio) -> None:
    good = record_run(studio)
    studio.recording_panel.open(good)
    wait_until(lambda: studio.replay.latest().path == str(good))
    bad = studio.recordings_dir / "bad.mcap"
    bad.write_text("not a recording")
    studio.recording_panel.open(bad)
    wait_until(lambda: studio.replay.latest().error is not None)
    view = studio.replay.latest()
    assert "not an MCAP file" in view.error and view.path == str(good)
    wait_until(lambda: "cannot open" in studio.recording_panel.controls["compare"].content)
    assert studio.sim.alive and studio.display.alive


def test_a_recordings_folder_that_cannot_be_made_stops_nothing(tmp_path: Path) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    studio, server = make_studio(blocker / "recordings")
    try:
        studio.post(Record(True))
        wait_until(lambda: studio.sim.status.recording_error is not None)
        assert studio.sim.status.recording is None
        studio.post(Play(True))
        wait_until(lambda: studio.sim.session.metrics.frames > 10)
        assert studio.sim.alive
    finally:
        studio.stop()
        server.stop()


def test_serve_refuses_a_bad_replay_file_before_starting(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n")
    assert main(["serve", "--replay", str(bad), "--port", "0"]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and str(bad) in err
