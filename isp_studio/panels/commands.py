"""What viser callbacks may do: post a command to the sim thread, or swap the parameter snapshot.

viser runs plain callbacks on a 32-thread pool, concurrently and unordered, and the sim thread
alone owns the Session and so the pymunk Space (docs/architecture.md, "Threads of the studio").
The two ways across are defined here:

- `CommandQueue`: callbacks `post()` frozen commands (`Play`, `Step`, `Reset`, `Switch`,
  `SetSpeed`, `Record`, `Hold`, `SetPreset`); the sim thread drains them between ticks, in
  posting order.
- `ParamsSlot`: one immutable `Params` snapshot. `update(fn)` applies `fn(old) -> new` under a
  lock, so two concurrent slider callbacks cannot lose each other's change (a plain get/replace/
  set would); the sim thread reads `get()` once per tick.
- `LatestSlot`: a latest-wins mailbox from the sim thread to the display thread. A new value
  replaces an unread one (a slow display skips ticks, it never queues them). What travels in
  it is a `Published`: the immutable Tick, the world snapshot, the parameters the tick used
  and the sim's `SimStatus`.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, TypeVar

from ..isp.params import Params
from ..runtime import Tick
from ..sim2d import WorldSnapshot

T = TypeVar("T")

#: Sim speed range, as a multiple of real time.
SPEED_MIN = 0.25
SPEED_MAX = 4.0


@dataclass(frozen=True)
class Play:
    """Run (True) or pause (False) the sim."""

    playing: bool


@dataclass(frozen=True)
class Step:
    """Advance one tick while paused (ignored while playing)."""


@dataclass(frozen=True)
class Reset:
    """Start the current scenario again (same seed and agents) with the current parameters."""


@dataclass(frozen=True)
class Switch:
    """Start a (possibly different) scenario, seed and agent count with the current parameters."""

    scenario: str
    seed: int
    agents: int | None


@dataclass(frozen=True)
class SetSpeed:
    """Run at `factor` × real time (clipped into [SPEED_MIN, SPEED_MAX])."""

    factor: float


@dataclass(frozen=True)
class Record:
    """Start (True) or stop (False) recording. Starting restarts the run: one file per run,
    from its first frame, so that a replay with the recorded parameters decides alike. Either
    is a no-op in its own state: starting while recording keeps the file being written."""

    on: bool


@dataclass(frozen=True)
class Hold:
    """Hold the current frame (True) or let go (False).

    While held, the sim is paused and re-runs the pipeline on the held frame, with the state it
    had before that frame, at every parameter change: the views show what a change does to the
    same tick, and nothing else moves. Play, Step, Reset, Switch and Record let go.
    """

    on: bool


@dataclass(frozen=True)
class SetPreset:
    """The preset now in effect is `name` (what the metrics and the status show)."""

    name: str


SimCommand = Play | Step | Reset | Switch | SetSpeed | Record | Hold | SetPreset


@dataclass(frozen=True)
class SimStatus:
    """What the sim thread reports besides the tick.

    Attributes:
        scenario, seed, agents: the running world.
        preset: the name of the loaded preset (for the metrics).
        playing: running (True) or paused.
        speed: the requested multiple of real time.
        realtime_factor: simulated seconds per wall second over the last second (NaN before
            enough ticks); below `speed` when ticks take longer than their period.
        done: the goal was reached or time ran out (the sim paused itself).
        error: the last tick's exception as one line, or None.
        run_id: increases with every new session (reset or switch).
        recording: the file being recorded into, or None.
        recorded: the last file a recording was closed into (None before the first).
        recording_frames: frames written into the current (or last) recording.
        recording_error: why the last recording stopped early or could not start, or None.
        held: the frame is held (`Hold`): the views show it re-decided with the current
            parameters.
        tick_id: the number of the tick shown in this run (1 = the first; 0 before any).
    """

    scenario: str
    seed: int
    agents: int | None
    preset: str
    playing: bool
    speed: float
    realtime_factor: float
    done: bool = False
    error: str | None = None
    run_id: int = 0
    recording: str | None = None
    recorded: str | None = None
    recording_frames: int = 0
    recording_error: str | None = None
    held: bool = False
    tick_id: int = 0


@dataclass(frozen=True)
class Published:
    """One immutable message from the sim thread to the display thread.

    Attributes:
        tick: the newest tick; None right after a reset or switch (nothing computed yet).
        snapshot: the world as of `tick` (or as built, when tick is None).
        params: the parameter snapshot the tick used.
        status: the sim's state.
    """

    tick: Tick | None
    snapshot: WorldSnapshot
    params: Params
    status: SimStatus


class CommandQueue:
    """A thread-safe FIFO of `SimCommand`s; `post` never blocks (callbacks must not)."""

    def __init__(self) -> None:
        self._queue: queue.SimpleQueue[SimCommand] = queue.SimpleQueue()
        #: Set on every post, so a sleeping sim thread wakes at once.
        self.posted = threading.Event()

    def post(self, command: SimCommand) -> None:
        """Queue `command` for the sim thread."""
        self._queue.put(command)
        self.posted.set()

    def drain(self) -> list[SimCommand]:
        """Every queued command, oldest first (the sim thread calls this between ticks)."""
        self.posted.clear()
        commands: list[SimCommand] = []
        while True:
            try:
                commands.append(self._queue.get_nowait())
            except queue.Empty:
                return commands


class ParamsSlot:
    """The one current `Params` snapshot, replaced whole (never mutated).

    `version` increases on every change, so readers (the display thread) can tell cheaply
    whether anything changed since they last looked.
    """

    def __init__(self, params: Params) -> None:
        self._lock = threading.Lock()
        self._params = params
        self._version = 0
        self._watchers: list[Callable[[], None]] = []

    def watch(self, changed: Callable[[], None]) -> None:
        """Call `changed()` after every change (in the changing thread; it must not block)."""
        self._watchers.append(changed)

    def _notify(self) -> None:
        for changed in self._watchers:
            changed()

    def get(self) -> Params:
        """The current snapshot."""
        with self._lock:
            return self._params

    @property
    def version(self) -> int:
        """Increases with every change of the snapshot."""
        with self._lock:
            return self._version

    def snapshot(self) -> tuple[Params, int]:
        """(params, version), read together."""
        with self._lock:
            return self._params, self._version

    def set(self, params: Params) -> None:
        """Replace the snapshot."""
        with self._lock:
            changed = params != self._params
            if changed:
                self._params = params
                self._version += 1
        if changed:
            self._notify()

    def update(self, change: Callable[[Params], Params]) -> Params:
        """Replace the snapshot by `change(current)` atomically and return the new one.

        If `change` raises (e.g. `ParamError` for an invalid value), the snapshot is kept and
        the exception propagates.
        """
        with self._lock:
            params = change(self._params)
            changed = params != self._params
            if changed:
                self._params = params
                self._version += 1
        if changed:
            self._notify()
        return params


class LatestSlot(Generic[T]):
    """A latest-wins mailbox: `put` replaces any unread value; `take` returns the newest once."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._value: T | None = None
        self._fresh = False

    def put(self, value: T) -> None:
        """Publish `value`, dropping an unread older one."""
        with self._cond:
            self._value = value
            self._fresh = True
            self._cond.notify_all()

    def take(self, timeout_s: float | None = None) -> T | None:
        """The newest value not yet taken, waiting up to `timeout_s`; None if nothing new."""
        with self._cond:
            if not self._fresh:
                self._cond.wait(timeout_s)
            if not self._fresh:
                return None
            self._fresh = False
            return self._value

    def peek(self) -> T | None:
        """The newest value, taken or not (None before the first put)."""
        with self._cond:
            return self._value
