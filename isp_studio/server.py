"""The composition root of the studio: the viser server, the panels, the sim and display threads.

Threads (docs/architecture.md, "Threads of the studio"):

- **sim thread** (`SimLoop`) — the only owner of the `Session` and so of the pymunk Space. Between
  ticks it applies the queued commands (play/pause, step, reset, switch, speed), reads the one
  current `Params` snapshot for the whole tick, ticks at real time × speed (period
  `sim2d.DT_S / speed`) and publishes an immutable `Published` into a latest-wins slot. An
  exception inside a tick is caught, logged and shown; the sim pauses and can be reset.
- **display thread** (`DisplayLoop`) — takes the newest `Published` at most `DISPLAY_MAX_HZ`
  times a second and has every panel draw it inside `server.atomic()`. If drawing is slower than
  the sim, ticks are skipped (the slot holds one value), never queued.
- **viser's callback pool** (32 threads) — panel callbacks only post commands or swap the params
  snapshot; they never block on the sim.

`serve()` is what `isp-studio serve` calls; `Studio` is the same studio without the process
concerns (signals, printing), for tests that bring their own `viser.ViserServer(port=0)`.
"""

from __future__ import annotations

import collections
import ctypes
import faulthandler
import ipaddress
import logging
import math
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import cv2
import viser

from . import sim2d, viser_fixes
from .isp.params import Params
from .panels import (
    CommandQueue,
    CurvesPanel,
    Hold,
    LatestSlot,
    MetricsPanel,
    OverviewPanel,
    ParamsPanel,
    ParamsSlot,
    Play,
    PresetsPanel,
    ProfilesPanel,
    Published,
    Record,
    Reset,
    SetPreset,
    SetSpeed,
    SimCommand,
    SimPanel,
    SimStatus,
    Step,
    Switch,
    ViewsPanel,
    WorldPanel,
)
from .panels.commands import SPEED_MAX, SPEED_MIN
from .panels.recording_panel import RecordingPanel
from .panels.tune_panel import TunePanel
from .panels.views_panel import DETAIL_HZ_LIMIT, DetailGate, SurfaceOfTick, add_detail_rate
from .preset import MAX_PRESET_BYTES, Preset, Where
from .recording.reader import Recording
from .recording.source import ReplaySource, opening_params
from .recording.writer import Recorder, RecordingError, RunInfo
from .runtime import Session, Tick

logger = logging.getLogger(__name__)

#: The display draws at most this often. 30 Hz matches the sim's DT_S and the ~30 JPEG frames a
#: second Chromium was measured to take at 640×480 (docs/architecture.md).
DISPLAY_MAX_HZ = 30.0
#: Lower end of the "Display [Hz]" control (the display's rate while the sim plays).
DISPLAY_MIN_HZ = 1.0
#: A sim that falls further behind its schedule than this drops the debt instead of racing to
#: catch up (it then runs slower than real time, and the achieved factor says so).
MAX_LAG_S = 0.25
#: A paused sim wakes this often to notice a stop request.
IDLE_WAIT_S = 0.1
#: Window over which the achieved real-time factor is measured.
REALTIME_WINDOW_TICKS = 30
#: Threads are given this long to finish on stop.
JOIN_TIMEOUT_S = 5.0


def is_loopback(host: str) -> bool:
    """Whether binding `host` keeps the studio on this machine (127.0.0.0/8, ::1, localhost)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:  # a host name: assume it may be reachable from elsewhere
        return False


def default_recordings_dir() -> Path:
    """The per-user folder recordings go to (`recordings` in platformdirs' data folder)."""
    import platformdirs

    return platformdirs.user_data_path("isp-studio") / "recordings"


def recording_path(folder: Path, scenario: str, seed: int) -> Path:
    """A new file in `folder`: `<scenario>-seed<N>-<UTC time>.mcap` (numbered if taken)."""
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    path = folder / f"{scenario}-seed{seed}-{stamp}.mcap"
    number = 2
    while path.exists():
        path = folder / f"{scenario}-seed{seed}-{stamp}-{number}.mcap"
        number += 1
    return path


def _one_line(err: BaseException) -> str:
    text = " ".join(str(err).split())
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


class SimLoop:
    """The sim thread: owns a `Session`, applies commands, ticks on time, publishes results.

    Args:
        params: the parameter snapshot slot (read once per tick).
        commands: the command queue the panels post to.
        out: where each tick's `Published` goes (latest wins).
        scenario, seed, agents: the first run.
        preset_name: for the metrics.
        playing: start running (True) or paused.
        speed: multiple of real time, clipped into [SPEED_MIN, SPEED_MAX].
        recordings_dir: where `Record` writes its files (created when first needed).
        preset: the preset the studio started with, attached to recordings.

    Raises:
        sim2d.UnknownScenarioError, ValueError: from building the first Session.
    """

    def __init__(
        self,
        *,
        params: ParamsSlot,
        commands: CommandQueue,
        out: LatestSlot[Published],
        scenario: str,
        seed: int = 0,
        agents: int | None = None,
        preset_name: str = "default",
        playing: bool = True,
        speed: float = 1.0,
        recordings_dir: Path | None = None,
        preset: Preset | None = None,
    ) -> None:
        self._params = params
        self._commands = commands
        self._recordings_dir = recordings_dir
        self._preset = preset if preset is not None else Preset(preset_name)
        self._recorder: Recorder | None = None
        self._recorded: str | None = None
        self._recording_error: str | None = None
        self._out = out
        self._preset_name = preset_name
        self._playing = playing
        self._speed = float(min(max(speed, SPEED_MIN), SPEED_MAX))
        self._steps_pending = 0
        self._recording_frames = 0
        self._error: str | None = None
        self._run_id = 0
        self._last: Tick | None = None
        #: While a frame is held: the parameters its shown decision used (None: not held).
        self._held_params: Params | None = None
        self._last_params: Params = params.get()
        self._tick_times: collections.deque[tuple[float, float]] = collections.deque(
            maxlen=REALTIME_WINDOW_TICKS
        )
        # Built here so that a bad first scenario fails the caller; the thread takes it over
        # when started and nobody else touches it afterwards.
        self._session = Session(
            params.get(), scenario, seed, agents=agents, preset=preset_name, full=True
        )
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="isp-sim", daemon=True)
        # A parameter change wakes the sim thread: a held frame is re-decided at once.
        params.watch(commands.posted.set)
        self._status = self._make_status()
        self._publish()

    # -- control from other threads ----------------------------------------------------------

    def start(self) -> None:
        """Start the sim thread."""
        self._thread.start()

    def stop(self) -> None:
        """Ask the sim thread to finish and join it."""
        self._stop.set()
        self._commands.posted.set()
        if self._thread.is_alive():
            self._thread.join(JOIN_TIMEOUT_S)

    @property
    def alive(self) -> bool:
        """Whether the sim thread is running."""
        return self._thread.is_alive()

    @property
    def status(self) -> SimStatus:
        """The last published status."""
        return self._status

    @property
    def session(self) -> Session:
        """The current Session, for tests and diagnostics: read it, never step it."""
        return self._session

    # -- the thread ---------------------------------------------------------------------------

    def _run(self) -> None:
        try:
            self._loop()
        finally:
            self._stop_recording()

    def _loop(self) -> None:
        due = time.monotonic()
        while not self._stop.is_set():
            commands = self._commands.drain()
            for command in commands:
                if self._apply(command):
                    due = time.monotonic()
            if commands:
                self._publish()
            if self._held_params is not None:
                self._redecide()
            now = time.monotonic()
            stepping = self._steps_pending > 0 and not self._playing
            if stepping or (self._playing and now >= due):
                if stepping:
                    self._steps_pending -= 1
                else:
                    due = max(due + self._period_s(), now - MAX_LAG_S)
                self._tick()
                continue
            timeout = due - now if self._playing else IDLE_WAIT_S
            self._commands.posted.wait(max(0.0, timeout))

    def _period_s(self) -> float:
        return sim2d.DT_S / self._speed

    def _apply(self, command: SimCommand) -> bool:
        """Apply one command; True if the tick schedule should restart from now."""
        if isinstance(command, SetPreset):
            self._preset_name = command.name
            self._session.metrics.preset = command.name
            return False
        if isinstance(command, Hold):
            if command.on and self._last is not None and self._error is None:
                self._playing = False
                self._steps_pending = 0
                self._held_params = self._last_params
            else:
                self._held_params = None
            return True
        if not isinstance(command, SetSpeed):
            self._held_params = None  # moving on lets go of the held frame
        if isinstance(command, Play):
            if command.playing and self._session.done:
                self._new_session(self._session.scenario, self._session.seed, self._session.agents)
            self._playing = command.playing
            self._steps_pending = 0
            return True
        if isinstance(command, Step):
            if not self._playing:
                self._steps_pending += 1
            return False
        if isinstance(command, SetSpeed):
            self._speed = float(min(max(command.factor, SPEED_MIN), SPEED_MAX))
            return True
        if isinstance(command, Reset):
            s = self._session
            self._new_session(s.scenario, s.seed, s.agents)
            return True
        if isinstance(command, Switch):
            self._new_session(command.scenario, command.seed, command.agents)
            return True
        if isinstance(command, Record):
            # Record while recording (a second press that crossed the first) keeps the file.
            if command.on and self._recorder is None:
                self._start_recording()
            elif not command.on:
                self._stop_recording()
            return True
        logger.warning("unknown sim command %r", command)
        return False

    def _start_recording(self) -> None:
        """Restart the run and record it from its first frame (one file per run)."""
        old = self._session
        self._new_session(old.scenario, old.seed, old.agents)
        s = self._session
        if self._recordings_dir is None:
            self._recording_error = "this studio has no recordings folder"
            return
        path = recording_path(self._recordings_dir, s.scenario, s.seed)
        info = RunInfo(s.scenario, s.seed, s.agents, replace(self._preset, params=s.params))
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._recorder = Recorder(path, info)
        except (OSError, RecordingError) as err:
            self._recording_error = str(err)
            logger.warning("cannot record: %s", err)
            return
        self._recording_error = None

    def _stop_recording(self) -> None:
        recorder, self._recorder = self._recorder, None
        if recorder is None:
            return
        recorder.close()
        self._recorded = str(recorder.path)
        self._recording_frames = recorder.frames
        self._recording_error = recorder.error

    def _new_session(self, scenario: str, seed: int, agents: int | None) -> None:
        # A recording holds one run: a new run ends it.
        self._stop_recording()
        try:
            session = Session(
                self._params.get(),
                scenario,
                seed,
                agents=agents,
                preset=self._preset_name,
                full=True,
            )
        except Exception as err:  # A bad scenario or agent count must not end the sim thread.
            self._error = _one_line(err)
            if isinstance(err, ValueError):  # bad input (UnknownScenarioError is one too)
                logger.warning("cannot start %s seed %s: %s", scenario, seed, err)
            else:
                logger.exception("cannot start %s seed %s", scenario, seed)
            return
        self._session = session
        self._error = None
        self._last = None
        self._held_params = None
        self._run_id += 1
        self._tick_times.clear()

    def _tick(self) -> None:
        session = self._session
        try:
            params = self._params.get()
            if params is not session.params:
                session.set_params(params)
            tick = session.tick()
        except Exception as err:  # Any failure of a tick must pause the sim, not kill it.
            logger.exception("tick failed in %s at t=%.3f s", session.scenario, session.world.t_s)
            self._error = _one_line(err)
            self._playing = False
            self._publish()
            return
        self._error = None
        self._last = tick
        self._last_params = params
        self._tick_times.append((time.monotonic(), session.world.t_s))
        recorder = self._recorder
        if recorder is not None:
            recorder.record(session, tick)  # never raises; an error stops the recording
            if not recorder.active:
                self._stop_recording()
        if session.done:
            self._playing = False
            self._stop_recording()
        self._publish()

    def _redecide(self) -> None:
        """Re-run the held frame with the current parameters if they changed since."""
        params = self._params.get()
        if params is self._held_params:
            return
        try:
            tick = self._session.redecide(params)
        except Exception as err:  # as a tick: a failure is shown, the sim stays paused
            logger.exception("redecide failed in %s", self._session.scenario)
            self._error = _one_line(err)
            self._held_params = None
            self._publish()
            return
        self._error = None
        self._last = tick
        self._last_params = params
        self._held_params = params
        self._publish()

    def _make_status(self) -> SimStatus:
        s = self._session
        times = self._tick_times
        factor = math.nan
        if len(times) >= 2 and times[-1][0] > times[0][0]:
            factor = (times[-1][1] - times[0][1]) / (times[-1][0] - times[0][0])
        return SimStatus(
            scenario=s.scenario,
            seed=s.seed,
            agents=s.agents,
            preset=self._preset_name,
            playing=self._playing,
            speed=self._speed,
            realtime_factor=factor,
            done=s.done,
            error=self._error,
            run_id=self._run_id,
            recording=str(self._recorder.path) if self._recorder is not None else None,
            recorded=self._recorded,
            recording_frames=(
                self._recorder.frames if self._recorder is not None else self._recording_frames
            ),
            recording_error=self._recording_error,
            held=self._held_params is not None,
            tick_id=int(self._last.metrics.get("frames", 0)) if self._last is not None else 0,
        )

    def _publish(self) -> None:
        self._status = self._make_status()
        tick = self._last
        snapshot = tick.snapshot if tick is not None else self._session.world.snapshot()
        # The parameters the shown tick was decided with (a held frame's are the newest).
        params = self._last_params if tick is not None else self._session.params
        self._out.put(Published(tick=tick, snapshot=snapshot, params=params, status=self._status))


#: Prepares one panel's frame outside `server.atomic()` (the numpy/OpenCV work) and returns
#: what assigns the results to its handles inside it (None: nothing to draw).
Preparer = Callable[[Published], Callable[[], None] | None]
ParamsWatcher = Callable[[Params], None]


def deferred(draw: Callable[[Published], None]) -> Preparer:
    """A Preparer for a panel whose drawing is all assignments: it runs inside atomic()."""

    def prepare(view: Published) -> Callable[[], None]:
        return lambda: draw(view)

    return prepare


class DisplayLoop:
    """The display thread: draws the newest `Published` at most `max_hz` times a second.

    A frame has two phases. First every panel prepares its images and arrays (outside any
    lock); then, inside one `server.atomic()`, the parameter watchers run (if the parameters
    changed) and every panel assigns its handles. viser sends nothing while an atomic block is
    open, so the heavy work stays outside it: when the whole frame was drawn inside atomic(),
    the blocks covered most of the time on this loaded 2-core box and the browser received
    about one frame a second.

    Args:
        server: whose `atomic()` groups one frame's updates.
        source: the sim's latest-wins slot.
        params: the parameter slot; watchers run when its version changes (also while paused).
        preparers: one per panel, called with each drawn `Published`, in order.
        params_watchers: called with the new parameters after every change.
        housekeeping: called every iteration (at most `max_hz` times a second, also while
            nothing is drawn), outside atomic(): the `EchoReconciler` and the `MemoryTrimmer`.
        max_hz: the frame-rate cap.
        playing_hz: the cap, at most `max_hz`, after a frame of a playing sim that is not held
            (the "Display [Hz]" control); None: `max_hz`. A playing frame taken before it is
            due waits, and a newer one replaces it (a parameter change then shows with it); a
            paused or held frame, the answer to a user's change, is drawn at once.
    """

    def __init__(
        self,
        server: viser.ViserServer,
        source: LatestSlot[Published],
        params: ParamsSlot,
        *,
        preparers: Sequence[Preparer],
        params_watchers: Sequence[ParamsWatcher],
        housekeeping: Sequence[Callable[[], None]] = (),
        max_hz: float = DISPLAY_MAX_HZ,
        playing_hz: Callable[[], float] | None = None,
    ) -> None:
        self._server = server
        self._housekeeping = tuple(housekeeping)
        self._source = source
        self._params = params
        self._preparers = tuple(preparers)
        self._watchers = tuple(params_watchers)
        self._period_s = 1.0 / max_hz
        self._playing_hz = playing_hz
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="isp-display", daemon=True)
        self._params_version: int | None = None
        self._reported: set[str] = set()
        self._reported_lock = threading.Lock()
        #: Frames drawn so far, the last frame's cost and how long it held atomic(), in ms.
        self.frames = 0
        self.last_draw_ms = math.nan
        self.last_atomic_ms = math.nan

    def start(self) -> None:
        """Start the display thread."""
        self._thread.start()

    def stop(self) -> None:
        """Ask the display thread to finish and join it."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(JOIN_TIMEOUT_S)

    @property
    def alive(self) -> bool:
        """Whether the display thread is running."""
        return self._thread.is_alive()

    @property
    def errors(self) -> tuple[str, ...]:
        """The distinct drawing errors so far (each was logged once)."""
        with self._reported_lock:
            return tuple(sorted(self._reported))

    def draw(self, view: Published | None) -> None:
        """Draw one frame now: parameter watchers if the parameters changed, then `view`."""
        start = time.perf_counter()
        applies = (
            [self._guarded(prepare, view) for prepare in self._preparers]
            if view is not None
            else []
        )
        params, version = self._params.snapshot()
        locked = time.perf_counter()
        with self._server.atomic():
            if version != self._params_version:
                self._params_version = version
                for watcher in self._watchers:
                    self._guarded(watcher, params)
            for apply in applies:
                if apply is not None:
                    self._guarded(apply)
        end = time.perf_counter()
        self.last_draw_ms = (end - start) * 1e3
        self.last_atomic_ms = (end - locked) * 1e3
        self.frames += view is not None

    def _guarded(self, function: Callable[..., Any], *args: Any) -> Any:
        # A drawing bug must not stop the display (or the studio); it is logged once.
        try:
            return function(*args)
        except Exception as err:
            key = f"{getattr(function, '__qualname__', function)}: {_one_line(err)}"
            with self._reported_lock:
                new = key not in self._reported
                self._reported.add(key)
            if new:
                logger.exception("display: %s", key)
            return None

    def _run(self) -> None:
        # A playing frame taken before it is due waits here (a newer one replaces it); a paused
        # or held one is drawn at once, the `max_hz` cap aside.
        waiting: Published | None = None
        due_s = 0.0
        while not self._stop.is_set():
            wait_s = self._period_s
            if waiting is not None:
                wait_s = min(wait_s, max(0.0, due_s - time.monotonic()))
            taken = self._source.take(timeout_s=wait_s)
            for chore in self._housekeeping:
                self._guarded(chore)
            if taken is not None:
                waiting = taken
            start = time.monotonic()
            if waiting is not None and _paced(waiting) and start < due_s:
                continue
            if waiting is None and self._params.version == self._params_version:
                continue
            drawn, waiting = waiting, None
            self.draw(drawn)
            due_s = start + self.pace_s(drawn)
            rest = self._period_s - (time.monotonic() - start)
            if rest > 0:
                self._stop.wait(rest)

    def pace_s(self, drawn: Published | None) -> float:
        """How long the frame just drawn holds the display before the next may be drawn."""
        if self._playing_hz is None or drawn is None or not _paced(drawn):
            return self._period_s
        hz = self._guarded(self._playing_hz)  # None if it raised (logged once)
        if hz is None or not hz > 0.0:
            return self._period_s
        return max(self._period_s, 1.0 / hz)


def _paced(view: Published) -> bool:
    """Whether `view` is a frame of a playing sim, not held (drawn at the "Display [Hz]" rate)."""
    return view.status.playing and not view.status.held


class Studio:
    """The studio on a given viser server: panels wired to a sim thread and a display thread.

    Args:
        server: a running `viser.ViserServer` (tests use `port=0` and `get_port()`).
        preset: the preset to start with (its parameters are the baseline of the change marks).
        scenario, seed, agents: the first run.
        presets_dir: where presets are listed, loaded and saved (a folder alone, or
            `PresetFolders`; None: the user presets folder, then the shipped presets).
        playing: start the sim running.
        speed: multiple of real time.
        recordings_dir: where Record writes and Open recording lists (default: the user's
            data folder, `default_recordings_dir()`).
        replay: a recording to open at start (`serve --replay`).

    Call `start()` to run the threads and `stop()` to end them (the server is the caller's).
    """

    def __init__(
        self,
        server: viser.ViserServer,
        *,
        preset: Preset,
        scenario: str = "head_on",
        seed: int = 0,
        agents: int | None = None,
        presets_dir: Where = None,
        playing: bool = True,
        speed: float = 1.0,
        recordings_dir: Path | None = None,
        replay: Path | None = None,
    ) -> None:
        self.server = server
        # First, before a client can connect: fix 1 applies to the clients that connect later.
        self.fixes = viser_fixes.apply(
            server, max_upload_bytes=MAX_PRESET_BYTES, on_refused=self._on_upload_refused
        )
        self.params = ParamsSlot(preset.params)
        self.commands = CommandQueue()
        self.recordings_dir = (
            recordings_dir if recordings_dir is not None else default_recordings_dir()
        )
        self._replay_at_start = replay
        self.replay = ReplaySource(self.params.get, on_opened=self._on_recording_opened)
        self._published: LatestSlot[Published] = LatestSlot()
        self.sim = SimLoop(
            params=self.params,
            commands=self.commands,
            out=self._published,
            scenario=scenario,
            seed=seed,
            agents=agents,
            preset_name=preset.name,
            playing=playing,
            speed=speed,
            recordings_dir=self.recordings_dir,
            preset=preset,
        )

        gui = server.gui
        gui.configure_theme(
            titlebar_content=None, control_width="large", dark_mode=False, show_logo=False
        )
        gui.set_panel_label("isp-studio")
        gui.main_panel.dock_left()
        gui.main_panel.set_width(380)
        views = gui.add_panel()
        views.dock_right()
        views.set_width(700)

        camera = preset.params.camera
        with gui.add_folder("Simulation"):
            self.sim_panel = SimPanel(
                gui,
                self.commands,
                scenario=scenario,
                seed=seed,
                agents=agents,
                playing=playing,
                speed=speed,
                notify=self._notify_all,
            )
            self.world_panel = WorldPanel(server, preset.params, gui)
            self._gui_display_hz = gui.add_slider(
                "Display [Hz]",
                min=DISPLAY_MIN_HZ,
                max=DISPLAY_MAX_HZ,
                step=1.0,
                initial_value=DISPLAY_MAX_HZ,
                hint="how many frames a second the studio draws and sends to every open page "
                "while the sim runs; paused or held, every change is drawn at once. Each frame "
                "costs every page CPU: without a GPU one page at 30 takes about a core, so lower "
                "it when several pages share a small machine.",
            )
            self._gui_detail_hz = add_detail_rate(gui)
            self.metrics_panel = MetricsPanel(gui)
        with gui.add_folder("Parameters"):
            self.params_panel = ParamsPanel(gui, self.params, preset.params)
        with gui.add_folder("Presets", expand_by_default=False):
            self.presets_panel = PresetsPanel(
                gui,
                slot=self.params,
                loaded=preset,
                presets_dir=presets_dir,
                on_loaded=self._on_preset_loaded,
            )
        with gui.add_folder("Tune", expand_by_default=False):
            self.tune_panel = TunePanel(
                gui, slot=self.params, promises_from=preset, scenario=scenario
            )
        # First: the overview is the views panel's first tab, so the one shown at start.
        surfaces = SurfaceOfTick()
        self.overview_panel = OverviewPanel(
            gui,
            views,
            width_px=camera.width_px,
            height_px=camera.height_px,
            redraw=self._redraw,
            changed=self._changed_count,
            surfaces=surfaces,
        )
        self.views_panel = ViewsPanel(
            gui,
            views,
            width_px=camera.width_px,
            height_px=camera.height_px,
            layers=lambda: self.overview_panel.layers,
            gate=DetailGate(lambda: self.detail_hz),
            surfaces=surfaces,
        )
        self.profiles_panel = ProfilesPanel(
            gui, views, width_px=camera.width_px, gate=DetailGate(lambda: self.detail_hz)
        )
        self.curves_panel = CurvesPanel(gui, views, preset.params)
        with gui.add_folder("Recording"):
            self.recording_panel = RecordingPanel(
                server,
                gui,
                views,
                commands=self.commands,
                source=self.replay,
                recordings_dir=self.recordings_dir,
                notify=self._notify_all,
                width_px=camera.width_px,
                height_px=camera.height_px,
            )
        server.on_client_connect(self.world_panel.on_connect)
        # After every control exists: it watches all of them.
        self.echoes = viser_fixes.EchoReconciler(server)

        self.display = DisplayLoop(
            server,
            self._published,
            self.params,
            preparers=(
                deferred(self.sim_panel.draw),
                deferred(self.metrics_panel.draw),
                self.views_panel.prepare,
                self.overview_panel.prepare,
                deferred(self.profiles_panel.draw),
                deferred(self.world_panel.draw),
                deferred(self.recording_panel.draw),
            ),
            params_watchers=(
                self.params_panel.refresh,
                self.presets_panel.on_params,
                self.curves_panel.on_params,
                self.world_panel.on_params,
            ),
            housekeeping=(self.echoes.run_due, MemoryTrimmer(), self.recording_panel.draw_replay),
            playing_hz=lambda: self.display_hz,
        )

    @property
    def display_hz(self) -> float:
        """The "Display [Hz]" control's value: the display's frame-rate cap while the sim plays."""
        return float(self._gui_display_hz.value)

    @display_hz.setter
    def display_hz(self, value: float) -> None:
        self._gui_display_hz.value = float(min(max(value, DISPLAY_MIN_HZ), DISPLAY_MAX_HZ))

    @property
    def detail_hz(self) -> float:
        """The "Detail tabs [Hz]" control's value (0: the detail tabs draw once per run)."""
        return float(self._gui_detail_hz.value)

    @detail_hz.setter
    def detail_hz(self, value: float) -> None:
        self._gui_detail_hz.value = float(min(max(value, 0.0), DETAIL_HZ_LIMIT))

    def _changed_count(self, params: Params) -> int:
        # The display thread, once per drawn frame: a dict comparison of ~70 values.
        baseline = self.params_panel.baseline.flat()
        return sum(1 for key, value in params.flat().items() if baseline.get(key) != value)

    def _redraw(self) -> None:
        # Any thread: the newest tick goes back into the slot, so the display draws it again.
        latest = self._published.peek()
        if latest is not None:
            self._published.put(latest)

    def _on_preset_loaded(self, preset: Preset) -> None:
        # A loaded preset is the new baseline: its values become current and unchanged, and
        # its name is the one the metrics and the overview show from now on.
        self.commands.post(SetPreset(preset.name))
        self.params_panel.set_baseline(preset.params)
        self.params_panel.apply(preset.params)

    def _on_recording_opened(self, recording: Recording) -> None:
        # The replay thread: the recording's parameters become current and the baseline (as a
        # loaded preset's do), so the count starts at 0 and every change shows what it does;
        # the live sim pauses so that the replay has the cores.
        params = opening_params(recording)
        self.params_panel.set_baseline(params)
        self.params_panel.apply(params)
        self.commands.post(Play(False))

    def _on_upload_refused(self, client_id: int, filename: str, size_bytes: int) -> None:
        # viser's event loop: only GUI assignments and a notification.
        client = self.server.get_clients().get(client_id)
        self.presets_panel.refuse_upload(filename, size_bytes, client)

    def _notify_all(self, title: str, body: str) -> None:
        for client in self.server.get_clients().values():
            client.add_notification(title, body, color="red", auto_close_seconds=8.0)

    def latest(self) -> Published | None:
        """The newest published tick (whether drawn or not)."""
        return self._published.peek()

    def post(self, command: SimCommand) -> None:
        """Post a command to the sim thread (what the panels do)."""
        self.commands.post(command)

    def start(self) -> None:
        """Start the sim, replay and display threads (and open `replay`, if given).

        Also limits OpenCV to one thread in this process: its pool split each small call (the
        colour tables, viser's image encoding) over both cores of the 2-core box, which the
        browser needs, and the studio with no page open used 0.70 cores with the pool and
        0.57 without (medians of four alternating 6 s runs, crowd). The results do not change:
        a 300-tick crowd run gave the same commands and fields, tick for tick, on 1 and 2.
        """
        cv2.setNumThreads(1)
        self.sim.start()
        self.replay.start()
        self.display.start()
        if self._replay_at_start is not None:
            self.recording_panel.open(self._replay_at_start)

    def stop(self) -> None:
        """Stop and join the threads and a running study (the viser server keeps running; a
        recording is closed)."""
        self.tune_panel.stop()
        self.sim.stop()
        self.replay.stop()
        self.display.stop()


#: How often the studio hands freed heap memory back to the system [s] (see `MemoryTrimmer`).
TRIM_PERIOD_S = 30.0


class MemoryTrimmer:
    """Calls glibc's `malloc_trim(0)` at most every `period_s` (a no-op without glibc).

    The display and sim threads allocate and free megabytes of frame arrays every second;
    glibc keeps freed memory in per-thread arenas, so the studio's resident size crept up by
    ~20 MB over 10 minutes of soak although `tracemalloc` saw +1.5 MB of live Python objects
    and 40 resets left one `Session` alive (docs/reliability.md). Trimming gives that memory
    back; it costs ~1 ms.
    """

    def __init__(self, period_s: float = TRIM_PERIOD_S) -> None:
        self._period_s = period_s
        self._next_s = time.monotonic() + period_s
        self.trims = 0
        try:
            self._trim: Callable[[int], int] | None = ctypes.CDLL("libc.so.6").malloc_trim
        except (OSError, AttributeError):  # not glibc
            self._trim = None

    def __call__(self) -> None:
        now = time.monotonic()
        if self._trim is None or now < self._next_s:
            return
        self._next_s = now + self._period_s
        self._trim(0)
        self.trims += 1


def quiet_websockets() -> None:
    """Silence the websockets server's logger (`serve` does this; tests may too).

    Chromium's speculative connections make it log harmless handshake tracebacks
    (docs/architecture.md).
    """
    for name in ("websockets.server", "websockets"):
        logging.getLogger(name).setLevel(logging.CRITICAL)


def serve(
    *,
    preset: Preset,
    scenario: str = "head_on",
    seed: int = 0,
    agents: int | None = None,
    host: str = "127.0.0.1",
    port: int = 8080,
    presets_dir: Where = None,
    replay: Path | None = None,
) -> int:
    """Run the studio until Ctrl-C or SIGTERM; returns the exit code (0). SIGUSR1 prints
    every thread's stack on stderr (the studio goes on).

    Binds `host` (127.0.0.1 unless asked otherwise; an address other than loopback is
    reachable from the network and gets a warning on stderr). A busy port silently becomes the
    next free one in viser, so the printed URL uses the port actually bound.
    """
    quiet_websockets()
    if not is_loopback(host):
        print(
            f"isp-studio: warning: binding {host}: the studio (which can write presets) is "
            "reachable from other machines",
            file=sys.stderr,
        )
    server = viser.ViserServer(host=host, port=port, verbose=False)
    stop = threading.Event()
    restore: dict[int, Any] = {}
    dump_signal = getattr(signal, "SIGUSR1", None)  # not on Windows
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            restore[sig] = signal.signal(sig, lambda *_: stop.set())
        if dump_signal is not None:
            # `kill -USR1 PID` prints every thread's stack on stderr and the studio goes on:
            # how to see where a studio that does not answer (or does not stop) is waiting.
            faulthandler.register(dump_signal, all_threads=True)
    studio: Studio | None = None
    try:
        studio = Studio(
            server,
            preset=preset,
            scenario=scenario,
            seed=seed,
            agents=agents,
            presets_dir=presets_dir,
            replay=replay,
        )
        studio.start()
        shown_host = "127.0.0.1" if host in ("0.0.0.0", "::") else host
        if ":" in shown_host:  # an IPv6 literal goes in brackets in a URL
            shown_host = f"[{shown_host}]"
        print(
            f"isp-studio: serving on http://{shown_host}:{server.get_port()} "
            f"(preset {preset.name}, scenario {scenario}); Ctrl-C to stop",
            flush=True,
        )
        print(f"isp-studio: presets are saved to {studio.presets_panel.save_folder}", flush=True)
        while not stop.wait(0.5):
            pass
    finally:
        if studio is not None:
            studio.stop()
        server.stop()
        for sig, handler in restore.items():
            signal.signal(sig, handler)
        if restore and dump_signal is not None:
            faulthandler.unregister(dump_signal)
    return 0
