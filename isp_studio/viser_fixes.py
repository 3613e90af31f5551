"""Four fixes for viser 1.1 that the studio's load test found, kept in one place.

1. **Waking the sender from other threads.** `AsyncMessageBuffer.push` calls
   `asyncio.Event.set()` on its `message_event` directly from whichever thread queued the
   message (the display thread, viser's callback pool), and again through
   `call_soon_threadsafe`. `asyncio.Event` is not thread-safe: the direct call walks the
   event's waiters while the event loop adds or removes one, and under load it raised
   `RuntimeError: deque mutated during iteration` in the display thread, which then dropped
   the rest of that frame's updates. `apply()` gives the server's buffers an event whose `set()`
   from a foreign thread is handed to the loop instead (the direct call only served
   synchronous readers, and viser has none).

2. **Crossed slider echoes.** When a client moves a control, viser echoes the new value to
   every client *except the sender*. Two clients whose updates cross in flight therefore end
   apart: the server keeps the update it processed last, and the client that sent it receives
   the other client's (earlier) value and shows that. `broadcast_value()` sends a control's
   current value to every client, the sender included; `EchoReconciler` calls it for a control
   that more than one client moved, once the clients have left it alone for `QUIET_S`, so
   every page ends on the server's value without fighting a drag in progress. A control only
   one client moved is not re-sent: that client's newer value may still be on its way (a
   loaded page sent a key press 0.37 s after showing it), and the server's older value sent
   back then replaced it on the page, so the next press stepped from the old value.

3. **Lost updates.** The browser sends GUI updates through one 50 ms throttle shared by *all*
   controls, keeping only the latest message: a page that moves β and then α within 50 ms
   never sends β, and goes on showing a β the server never received (the 5-page load test
   ended with one page on a stale β in 2 of 4 runs). The server cannot know, so once no client
   has moved any control for `IDLE_S` after a client moved one, `EchoReconciler` re-sends every
   control, once (an update then in flight is as unlikely as it gets): such a page falls back
   to the value in effect a second after its user stops. A re-send can still cross an update:
   a page that moved a control just as the re-send left shows the older value after its own
   (a page in Chromium showed α = 25.5 while the server held 25.0). That update counts as a move
   like any other, so the next sweep corrects the page once the clients are idle again.
   Sweeping only after a move (earlier: every 2 s while idle, forever) leaves a page that
   resumes after a longer pause nothing to cross.

4. **Unbounded uploads.** viser buffers every part of an upload in memory and hands the studio
   the assembled file; it has no size limit, so a client could make the server hold any amount
   before the studio's own size check runs. `apply()` refuses a transfer whose declared
   size is over the limit when it starts, and drops one the moment its parts add up to more
   (a client may lie about the size), keeping nothing of it.

Each fix applies to one server (`apply(server, ...)` for 1 and 4, `EchoReconciler(server)`
for 2 and 3): viser's classes are never patched, so a `ViserServer` the studio did not make is
plain viser. Each fix first checks that the viser internals it relies on are there; if one is
missing (a viser release changed them), the fix is skipped with a `ViserFixSkipped` warning
naming what is missing, and the studio runs without it. pyproject.toml bounds viser below 1.2
for the same reason. Each fix is written up as the upstream bug report it would be, with its
reproduction, in docs/viser-fixes.md; tests/test_viser_fixes.py reproduces each bug on plain
viser and shows the fix.
"""

from __future__ import annotations

import asyncio
import math
import threading
import time
import typing
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import viser
from viser import _messages


class LoopSafeEvent(asyncio.Event):
    """An `asyncio.Event` that may be `set()` from any thread: off the loop, it defers to it.

    Off the loop, a `set()` while an earlier one is on its way to the loop does nothing: viser
    sets the event for every message queued, a dozen or more per drawn frame, and each
    hand-over writes to the loop's wake-up pipe and wakes the loop once more (18 % of the
    display thread's time in a py-spy profile of the studio). Skipping is safe: the pending
    `set()` runs after the skipped message was queued and wakes every waiter then, and viser's
    sender reads the message counter before it waits, on the loop with nothing in between.
    Skipping because the event is already set would not be: every client's sender waits on the
    broadcast buffer's event, and one that wakes clears it before another starts waiting.
    """

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        super().__init__()
        self._owner_loop = loop
        self._handing_over = False

    def set(self) -> None:
        try:
            running = asyncio.get_running_loop()
        except RuntimeError:
            running = None
        if running is self._owner_loop:
            super().set()
            return
        if self._handing_over:
            return
        self._handing_over = True
        try:
            self._owner_loop.call_soon_threadsafe(self._set_on_loop)
        except RuntimeError:  # the loop is closed: nobody waits any more
            self._handing_over = False

    def _set_on_loop(self) -> None:
        # Cleared first: a set() from now on hands over again, and this one wakes the waiters
        # after every message queued before it.
        self._handing_over = False
        super().set()


class ViserFixSkipped(UserWarning):
    """A fix could not be applied: the viser internals it relies on are not there."""


def _skip(fix: str, missing: str) -> bool:
    warnings.warn(
        f"viser_fixes: {fix} not applied: viser {viser.__version__} has no {missing} "
        "(docs/viser-fixes.md)",
        ViserFixSkipped,
        stacklevel=3,
    )
    return False


#: Called with (client id, file name, bytes declared or received) for a refused upload.
UploadRefused = Callable[[int, str, int], None]


@dataclass(frozen=True)
class Applied:
    """Which of fixes 1 and 4 `apply` could apply to a server."""

    loop_safe_events: bool
    upload_limit: bool


def apply(
    server: viser.ViserServer, *, max_upload_bytes: int, on_refused: UploadRefused
) -> Applied:
    """Apply fixes 1 and 4 to `server` (right after creating it, before clients connect).

    Fix 1 gives the server's broadcast buffer, and the buffer of every client that connects from
    now on, a `LoopSafeEvent`. Fix 4 replaces this server's two upload handlers with ones that
    refuse an upload over `max_upload_bytes`, calling `on_refused`.
    """
    return Applied(
        loop_safe_events=_use_loop_safe_events(server),
        upload_limit=_limit_uploads(server, max_upload_bytes, on_refused),
    )


def _swap_event(buffer: Any) -> None:
    """Give `buffer` a `LoopSafeEvent` (on its loop, before anything waits on the event)."""
    old = buffer.message_event
    new = LoopSafeEvent(buffer.event_loop)
    if old.is_set():
        asyncio.Event.set(new)
    buffer.message_event = new


def _use_loop_safe_events(server: viser.ViserServer) -> bool:
    fix = "fix 1 (loop-safe message events)"
    websock = getattr(server, "_websock_server", None)
    broadcast = getattr(websock, "_broadcast_buffer", None)
    if not isinstance(getattr(broadcast, "message_event", None), asyncio.Event):
        return _skip(fix, "_websock_server._broadcast_buffer.message_event (an asyncio.Event)")
    if not isinstance(getattr(broadcast, "event_loop", None), asyncio.AbstractEventLoop):
        return _skip(fix, "_websock_server._broadcast_buffer.event_loop")
    if not callable(getattr(websock, "on_client_connect", None)):
        return _skip(fix, "_websock_server.on_client_connect")
    loop = broadcast.event_loop
    # On the loop: no producer waits on the broadcast event before a client connects, and
    # viser's window generator looks for messages before it waits, so none is missed.
    try:
        on_loop = asyncio.get_running_loop() is loop
    except RuntimeError:
        on_loop = False
    if on_loop:
        _swap_event(broadcast)
    else:
        asyncio.run_coroutine_threadsafe(_on_loop(_swap_event, broadcast), loop).result(timeout=5)

    def on_connect(connection: Any) -> None:
        # Runs on the loop after the client's buffer exists and before its producer starts.
        buffer = getattr(getattr(connection, "_state", None), "message_buffer", None)
        if isinstance(getattr(buffer, "message_event", None), asyncio.Event):
            _swap_event(buffer)

    websock.on_client_connect(on_connect)
    return True


async def _on_loop(function: Callable[[Any], None], argument: Any) -> None:
    function(argument)


_UPLOAD_START_FIELDS = {"filename", "part_count", "size_bytes", "transfer_uuid"}
_UPLOAD_PART_FIELDS = {"content", "transfer_uuid"}


def _limit_uploads(server: viser.ViserServer, max_bytes: int, on_refused: UploadRefused) -> bool:
    fix = "fix 4 (upload size limit)"
    gui = server.gui
    interface = getattr(gui, "_websock_interface", None)
    states = getattr(gui, "_current_file_upload_states", None)
    start = getattr(gui, "_handle_file_transfer_start", None)
    part = getattr(gui, "_handle_file_transfer_part", None)
    for name, found in (
        (
            "GuiApi._websock_interface.register_handler",
            getattr(interface, "register_handler", None),
        ),
        (
            "GuiApi._websock_interface.unregister_handler",
            getattr(interface, "unregister_handler", None),
        ),
        ("GuiApi._handle_file_transfer_start", start),
        ("GuiApi._handle_file_transfer_part", part),
    ):
        if not callable(found):
            return _skip(fix, name)
    if not isinstance(states, dict):
        return _skip(fix, "GuiApi._current_file_upload_states")
    for message, fields in (
        (_messages.FileTransferStartUpload, _UPLOAD_START_FIELDS),
        (_messages.FileTransferPart, _UPLOAD_PART_FIELDS),
    ):
        if not fields <= set(typing.get_type_hints(message)):
            return _skip(fix, f"{message.__name__} fields {', '.join(sorted(fields))}")
    assert interface is not None and start is not None and part is not None

    def limited_start(client_id: int, message: Any) -> None:
        # More parts than bytes only comes from a hostile client (empty parts would each cost a
        # buffer entry without counting towards the size).
        if message.size_bytes > max_bytes or message.part_count > max(message.size_bytes, 1):
            on_refused(client_id, message.filename, message.size_bytes)
            return
        start(client_id, message)

    def limited_part(client_id: int, message: Any) -> None:
        state = states.get(message.transfer_uuid)
        if state is not None:
            received = state.get("transferred_bytes", 0) + len(message.content)
            if received > max_bytes:
                states.pop(message.transfer_uuid, None)
                on_refused(client_id, state.get("filename", "?"), received)
                return
        part(client_id, message)

    for message, original, limited in (
        (_messages.FileTransferStartUpload, start, limited_start),
        (_messages.FileTransferPart, part, limited_part),
    ):
        limited.isp_upload_limit = max_bytes  # type: ignore[attr-defined]
        interface.unregister_handler(message, original)
        interface.register_handler(message, limited)
    return True


def applied_on(server: viser.ViserServer) -> Applied:
    """Which of fixes 1 and 4 are in effect on `server` (for tests and diagnostics)."""
    buffer = getattr(getattr(server, "_websock_server", None), "_broadcast_buffer", None)
    handlers = getattr(getattr(server.gui, "_websock_interface", None), "_incoming_handlers", {})
    limited = [
        any(hasattr(h, "isp_upload_limit") for h in handlers.get(message, ()))
        for message in (_messages.FileTransferStartUpload, _messages.FileTransferPart)
    ]
    return Applied(
        loop_safe_events=isinstance(getattr(buffer, "message_event", None), LoopSafeEvent),
        upload_limit=all(limited),
    )


def broadcast_value(handle: viser.GuiInputHandle[Any]) -> None:
    """Send `handle`'s current value to every client, the one that last set it included."""
    state = handle._impl
    state.gui_api._websock_interface.queue_message(
        _messages.GuiUpdateMessage(state.uuid, {"value": state.value})
    )


#: A control several clients moved is re-sent to every client this long after their last
#: update [s]: longer than the client's 50 ms send throttle, so a drag in progress is left alone.
QUIET_S = 0.3
#: Every control is re-sent (see 3. in the module docstring), once, when no client has moved
#: any control for this long [s] after one moved: a loaded page sent a key press 0.37 s after
#: showing it, and a sweep in between put the old value back on it. ~60 small GUI-only
#: messages; a page ignores an unchanged value.
IDLE_S = 1.0


class EchoReconciler:
    """Keeps every page showing the server's value of every input control.

    Args:
        server: whose input controls (all of them existing now, buttons excluded) to watch.
        quiet_s: a control moved by more than one client is re-sent this long after the last
            move.
        idle_s: every control is re-sent once no client has moved any control for this long
            after a client moved one (a sweep); then not until a client moves one again.
        clock: the time in seconds (monotonic), read at every move and every `run_due()`.

    `run_due()` does the sending; the studio's display thread calls it every iteration.
    """

    def __init__(
        self,
        server: viser.ViserServer,
        *,
        quiet_s: float = QUIET_S,
        idle_s: float = IDLE_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._quiet_s = quiet_s
        self._idle_s = idle_s
        self._clock = clock
        self._lock = threading.Lock()
        self._handles: dict[str, viser.GuiInputHandle[Any]] = {}
        handles = getattr(server.gui, "_gui_input_handle_from_uuid", None)
        if not isinstance(handles, dict):
            _skip("fixes 2 and 3 (echo reconciler)", "GuiApi._gui_input_handle_from_uuid")
        elif not hasattr(getattr(server.gui, "_websock_interface", None), "queue_message"):
            _skip("fixes 2 and 3 (echo reconciler)", "GuiApi._websock_interface.queue_message")
        else:
            self._handles = {
                uuid: handle for uuid, handle in list(handles.items()) if not handle._impl.is_button
            }
        self._last_move_s: dict[str, float] = {}  # uuid → the clients' last update
        self._movers: dict[str, set[int]] = {}  # uuid → clients that moved it since it was quiet
        self._last_any_move_s = -math.inf  # the clients' last update of any control
        self._moved_since_sweep = False
        self.sent = 0
        self.sweeps = 0
        for handle in self._handles.values():
            handle.on_update(self._mark)

    def _mark(self, event: viser.GuiEvent) -> None:
        if event.client_id is None:  # set by the server: viser already sent it to everyone
            return
        uuid = event.target._impl.uuid
        now = self._clock()
        with self._lock:
            self._last_move_s[uuid] = now
            self._last_any_move_s = now
            self._moved_since_sweep = True
            self._movers.setdefault(uuid, set()).add(event.client_id)

    @property
    def pending(self) -> int:
        """Controls moved by a client that have not been quiet for `quiet_s` since."""
        with self._lock:
            return len(self._movers)

    def run_due(self) -> None:
        """Re-send the controls that are due: quiet after moves by several clients, or every
        control once the clients are idle after a move (a sweep)."""
        now = self._clock()
        with self._lock:
            sweep = self._moved_since_sweep and now - self._last_any_move_s >= self._idle_s
            if sweep:  # a move from now on, one crossing this sweep too, makes the next one due
                self._moved_since_sweep = False
            # Between sweeps only the moved controls are looked at (this runs ~30 times a second).
            quiet = [
                uuid for uuid in self._movers if now - self._last_move_s[uuid] >= self._quiet_s
            ]
            crossed = [uuid for uuid in quiet if len(self._movers[uuid]) > 1]
            for uuid in quiet:
                del self._movers[uuid]
        if sweep:
            self.sweeps += 1
        resend = list(self._handles) if sweep else crossed
        for uuid in resend:
            handle = self._handles[uuid]
            if not handle._impl.removed:
                broadcast_value(handle)
                self.sent += 1
