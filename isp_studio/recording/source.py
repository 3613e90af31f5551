"""The studio's replay of a recording: a thread that re-decides recorded frames on demand.

`ReplaySource` owns one open recording and the frames re-decided so far with the studio's
current parameters (read from a callable once per batch of frames). Commands from the UI
(`Open`, `Seek`, `PlayReplay`, `StepReplay`, `Close`) are queued; the thread applies them,
re-decides what the position needs and publishes an immutable `ReplayView` (latest wins).

When the parameters change, every re-decided frame is dropped and the frames up to the
position are decided again, in batches, so that a command (another seek, another change) is
taken between two batches. What is kept per frame is small (the command and the H profile),
so scrubbing back and forth never re-runs the pipeline. Nothing here imports viser: the
studio's panel draws the views.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..isp.control import Command
from ..isp.params import Params
from ..isp.pipeline import PipelineState, initial_state, run_pipeline
from .reader import Recording, read_recording
from .replay import ACCEL_TOLERANCE, recorded_params
from .writer import RecordingError

logger = logging.getLogger(__name__)

#: Frames re-decided between two looks at the command queue and the parameters.
BATCH_FRAMES = 15
#: A paused source wakes this often to notice a stop request.
IDLE_WAIT_S = 0.1


@dataclass(frozen=True)
class Open:
    """Open a recording (replacing the open one)."""

    path: Path


@dataclass(frozen=True)
class Close:
    """Close the open recording."""


@dataclass(frozen=True)
class Seek:
    """Show frame `index` (clipped into the recording)."""

    index: int


@dataclass(frozen=True)
class PlayReplay:
    """Play (True) the frames at their recorded rate, or pause (False)."""

    playing: bool


@dataclass(frozen=True)
class StepReplay:
    """Show the next frame (pauses)."""


ReplayCommand = Open | Close | Seek | PlayReplay | StepReplay


@dataclass(frozen=True)
class ReplayView:
    """What the replay shows now, immutable.

    Attributes:
        version: increases with every view published.
        path: the open recording, or None.
        error: why the last Open failed, or None.
        frames: frames in the recording (0 when none is open).
        index: the frame shown (-1 when none).
        playing: playing at the recorded rate.
        busy: frames up to `index` are still being re-decided (the counts are partial).
        t_s: the frame's time.
        labels: the frame's label image (None when none is shown).
        band: the rows of the band for the current parameters.
        recorded: the recorded command of the frame (None if the recording has none).
        recomputed: the command re-decided with the current parameters.
        h_profile: the re-decided H profile (W,), -inf where hard.
        a_max: the re-decided a_max profile (W,).
        differing: frames among 0..index whose decision differs from the recording.
        compared: frames among 0..index with a recorded command.
    """

    version: int
    path: str | None = None
    error: str | None = None
    frames: int = 0
    index: int = -1
    playing: bool = False
    busy: bool = False
    t_s: float = 0.0
    labels: np.ndarray | None = None
    band: slice | None = None
    recorded: Command | None = None
    recomputed: Command | None = None
    h_profile: np.ndarray | None = None
    a_max: np.ndarray | None = None
    differing: int = 0
    compared: int = 0


def differs(recorded: Command | None, recomputed: Command) -> bool:
    """The decision differs: another column, another blocked state, or another acceleration."""
    if recorded is None:
        return False
    return (
        recorded.column != recomputed.column
        or recorded.blocked != recomputed.blocked
        or abs(recorded.accel - recomputed.accel) > ACCEL_TOLERANCE
    )


def opening_params(recording: Recording) -> Params:
    """The parameters the recording's first frame was decided with (its snapshot, else its
    attached preset, else the defaults)."""
    first = recording.frames[0].params
    return first if first is not None else recorded_params(recording)


class ReplaySource:
    """The replay thread.

    Args:
        params: returns the current parameter snapshot (the studio's `ParamsSlot.get`).
        on_opened: called on the replay thread with each recording that opened.
    """

    def __init__(
        self,
        params: Callable[[], Params],
        *,
        on_opened: Callable[[Recording], None] | None = None,
    ) -> None:
        self._params = params
        self._on_opened = on_opened
        self._queue: queue.SimpleQueue[ReplayCommand] = queue.SimpleQueue()
        self._posted = threading.Event()
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._version = 0
        self._view = ReplayView(version=0)
        self._thread = threading.Thread(target=self._run, name="isp-replay", daemon=True)
        self._recording: Recording | None = None
        self._error: str | None = None
        self._index = -1
        self._playing = False
        self._reset_decisions(None)

    # -- other threads -----------------------------------------------------------------------

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._posted.set()
        if self._thread.is_alive():
            self._thread.join(5.0)

    @property
    def alive(self) -> bool:
        """Whether the replay thread is running."""
        return self._thread.is_alive()

    def post(self, command: ReplayCommand) -> None:
        """Queue `command` for the replay thread (never blocks)."""
        self._queue.put(command)
        self._posted.set()

    def latest(self) -> ReplayView:
        """The newest view."""
        with self._lock:
            return self._view

    # -- the thread --------------------------------------------------------------------------

    def _reset_decisions(self, params: Params | None) -> None:
        self._decided_with = params
        self._state: PipelineState | None = None
        self._commands: list[Command] = []
        self._h: list[np.ndarray] = []
        self._a_max: list[np.ndarray] = []
        self._bands: list[slice] = []
        self._differs: list[bool] = []

    def _run(self) -> None:
        due = time.monotonic()
        while not self._stop.is_set():
            changed = self._drain()
            params = self._params()
            if params is not self._decided_with and params != self._decided_with:
                self._reset_decisions(params)
                changed = True
            if self._recording is not None and len(self._commands) <= self._index:
                self._decide(params, min(self._index + 1, len(self._commands) + BATCH_FRAMES))
                self._publish()
                continue
            now = time.monotonic()
            if self._playing and now >= due and self._recording is not None:
                if self._index + 1 >= len(self._recording.frames):
                    self._playing = False
                else:
                    self._index += 1
                    due = max(due + self._recording.frames[self._index].camera.dt_s, now - 0.25)
                changed = True
                if len(self._commands) <= self._index:
                    continue  # decide it first
            if changed:
                self._publish()
            timeout = max(0.0, due - now) if self._playing else IDLE_WAIT_S
            self._posted.wait(timeout)
            self._posted.clear()

    def _drain(self) -> bool:
        changed = False
        while True:
            try:
                command = self._queue.get_nowait()
            except queue.Empty:
                return changed
            changed = True
            self._apply(command)

    def _apply(self, command: ReplayCommand) -> None:
        if isinstance(command, Open):
            self._open(command.path)
        elif isinstance(command, Close):
            self._recording, self._index, self._playing = None, -1, False
            self._reset_decisions(None)
        elif self._recording is None:
            return
        elif isinstance(command, Seek):
            self._index = int(np.clip(command.index, 0, len(self._recording.frames) - 1))
        elif isinstance(command, PlayReplay):
            if command.playing and self._index + 1 >= len(self._recording.frames):
                self._index = 0  # play again from the start
            self._playing = command.playing
        elif isinstance(command, StepReplay):
            self._playing = False
            self._index = min(self._index + 1, len(self._recording.frames) - 1)

    def _open(self, path: Path) -> None:
        try:
            recording = read_recording(path)
            opening_params(recording)  # the attached preset must load, too
        except RecordingError as err:
            # A bad file changes nothing else: the open recording (if any) stays open.
            self._error = str(err)
            logger.warning("cannot open recording: %s", err)
            return
        self._recording, self._index, self._playing, self._error = recording, 0, False, None
        self._reset_decisions(None)
        if self._on_opened is not None:
            try:
                self._on_opened(recording)
            except Exception:  # the studio's reaction must not end the replay thread
                logger.exception("on_opened failed")

    def _decide(self, params: Params, until: int) -> None:
        """Re-decide frames up to (not including) `until` with `params`."""
        recording = self._recording
        assert recording is not None
        if self._state is None:
            self._state = initial_state(params.perception.window_frames)
        while len(self._commands) < until:
            frame = recording.frames[len(self._commands)]
            output = run_pipeline(frame.frame(), params, self._state, full=False)
            self._state = output.state
            self._commands.append(output.command)
            self._h.append(output.decision.h_profile.astype(np.float32))
            self._a_max.append(output.control_set.a_max.astype(np.float32))
            self._bands.append(output.band)
            self._differs.append(differs(frame.command, output.command))

    def _publish(self) -> None:
        recording, index = self._recording, self._index
        with self._lock:
            self._version += 1
            if recording is None:
                self._view = ReplayView(version=self._version, error=self._error)
                return
            frame = recording.frames[index]
            decided = len(self._commands) > index
            upto = min(index + 1, len(self._commands))
            compared = sum(f.command is not None for f in recording.frames[:upto])
            self._view = ReplayView(
                version=self._version,
                path=str(recording.path),
                error=self._error,
                frames=len(recording.frames),
                index=index,
                playing=self._playing,
                busy=not decided,
                t_s=frame.camera.t_s,
                labels=frame.labels(),
                band=self._bands[index] if decided else None,
                recorded=frame.command,
                recomputed=self._commands[index] if decided else None,
                h_profile=self._h[index] if decided else None,
                a_max=self._a_max[index] if decided else None,
                differing=int(sum(self._differs[:upto])),
                compared=compared,
            )
