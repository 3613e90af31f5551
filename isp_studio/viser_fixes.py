"""Three fixes for viser 1.1 that the studio's load test found, kept in one place.

1. **Waking the sender from other threads.** `AsyncMessageBuffer.push` calls
   `asyncio.Event.set()` on its `message_event` directly from whichever thread queued the
   message (the display thread, viser's callback pool), and again through
   `call_soon_threadsafe`. `asyncio.Event` is not thread-safe: the direct call walks the
   event's waiters while the event loop adds or removes one, and under load it raised
   `RuntimeError: deque mutated during iteration` in the display thread, which then dropped
   the rest of that frame's updates. `install()` gives every buffer an event whose `set()`
   from a foreign thread is handed to the loop instead (the direct call only served
   synchronous readers, and viser has none).

2. **Crossed slider echoes.** When a client moves a control, viser echoes the new value to
   every client *except the sender*. Two clients whose updates cross in flight therefore end
   apart: the server keeps the update it processed last, and the client that sent it receives
   the other client's (earlier) value and shows that. `broadcast_value()` sends a control's
   current value to every client, the sender included; `EchoReconciler` calls it for a control
   once the clients have left it alone for `QUIET_S`, so every page ends on the server's value
   without fighting a drag in progress.

3. **Lost updates.** The browser sends GUI updates through one 50 ms throttle shared by *all*
   controls, keeping only the latest message: a page that moves β and then α within 50 ms
   never sends β, and goes on showing a β the server never received (the 5-page load test
   ended with one page on a stale β in 2 of 4 runs). The server cannot know, so
   `EchoReconciler` also re-sends every control nobody is moving every `SWEEP_S`: such a page
   falls back to the value in effect within two seconds.

4. **Unbounded uploads.** viser buffers every part of an upload in memory and hands the studio
   the assembled file; it has no size limit, so a client could make the server hold any amount
   before the studio's own size check runs. `limit_uploads()` refuses a transfer whose declared
   size is over the limit when it starts, and drops one the moment its parts add up to more
   (a client may lie about the size), keeping nothing of it.

All four touch viser internals (`viser.infra`, the server's websocket interface), which is why
pyproject.toml bounds viser below 1.2; `tests/test_reliability.py` checks that they still
apply.
"""

from __future__ import annotations

import asyncio
import math
import threading
import time
from collections.abc import Callable
from typing import Any

import viser
from viser import _gui_api, _messages
from viser.infra import _async_message_buffer


class LoopSafeEvent(asyncio.Event):
    """An `asyncio.Event` that may be `set()` from any thread: off the loop, it defers to it."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        super().__init__()
        self._owner_loop = loop

    def set(self) -> None:
        try:
            running = asyncio.get_running_loop()
        except RuntimeError:
            running = None
        if running is self._owner_loop:
            super().set()
            return
        try:
            self._owner_loop.call_soon_threadsafe(super().set)
        except RuntimeError:  # the loop is closed: nobody waits any more
            pass


_original_init = _async_message_buffer.AsyncMessageBuffer.__init__


def _init_with_safe_event(self: Any, *args: Any, **kwargs: Any) -> None:
    _original_init(self, *args, **kwargs)
    self.message_event = LoopSafeEvent(self.event_loop)


def install() -> None:
    """Apply fixes 1 and 4 to every viser server created from now on (idempotent).

    Every `AsyncMessageBuffer` gets a `LoopSafeEvent`; the upload handlers check the limit set
    by `limit_uploads`. Called when `isp_studio.server` is imported, i.e. before any studio's
    `ViserServer` exists (viser binds its handlers when the server is built).
    """
    _async_message_buffer.AsyncMessageBuffer.__init__ = _init_with_safe_event  # type: ignore[method-assign]
    _gui_api.GuiApi._handle_file_transfer_start = _limited_start  # type: ignore[method-assign]
    _gui_api.GuiApi._handle_file_transfer_part = _limited_part  # type: ignore[method-assign]


#: Called with (client id, file name, bytes declared or received) for a refused upload.
UploadRefused = Callable[[int, str, int], None]

_original_start = _gui_api.GuiApi._handle_file_transfer_start
_original_part = _gui_api.GuiApi._handle_file_transfer_part


def limit_uploads(server: viser.ViserServer, max_bytes: int, on_refused: UploadRefused) -> None:
    """Refuse any upload to `server` over `max_bytes`, calling `on_refused` (see fix 4)."""
    server.gui._isp_upload_limit = (max_bytes, on_refused)  # type: ignore[attr-defined]


def _limited_start(self: Any, client_id: int, message: Any) -> None:
    limit = getattr(self, "_isp_upload_limit", None)
    # More parts than bytes only comes from a hostile client (empty parts would each cost a
    # buffer entry without counting towards the size).
    if limit is not None and (
        message.size_bytes > limit[0] or message.part_count > max(message.size_bytes, 1)
    ):
        limit[1](client_id, message.filename, message.size_bytes)
        return
    _original_start(self, client_id, message)


def _limited_part(self: Any, client_id: int, message: Any) -> None:
    limit = getattr(self, "_isp_upload_limit", None)
    state = self._current_file_upload_states.get(message.transfer_uuid)
    if limit is not None and state is not None:
        received = state["transferred_bytes"] + len(message.content)
        if received > limit[0]:
            self._current_file_upload_states.pop(message.transfer_uuid, None)
            limit[1](client_id, state["filename"], received)
            return
    _original_part(self, client_id, message)


def installed_on(server: viser.ViserServer) -> bool:
    """Whether fixes 1 and 4 apply to `server` (it was created after `install()`)."""
    buffer = server._websock_server._broadcast_buffer
    handlers = server.gui._handle_file_transfer_start, server.gui._handle_file_transfer_part
    return isinstance(buffer.message_event, LoopSafeEvent) and [h.__func__ for h in handlers] == [
        _limited_start,
        _limited_part,
    ]


def broadcast_value(handle: viser.GuiInputHandle[Any]) -> None:
    """Send `handle`'s current value to every client, the one that last set it included."""
    state = handle._impl
    state.gui_api._websock_interface.queue_message(
        _messages.GuiUpdateMessage(state.uuid, {"value": state.value})
    )


#: A control the clients stopped moving is re-sent to every client this long after their last
#: update [s]: longer than the client's 50 ms send throttle, so a drag in progress is left alone.
QUIET_S = 0.3
#: Every control that no client moved in the last `QUIET_S` is re-sent this often [s] (see 3.
#: in the module docstring). ~60 small GUI-only messages; a page ignores an unchanged value.
SWEEP_S = 2.0


class EchoReconciler:
    """Keeps every page showing the server's value of every input control.

    Args:
        server: whose input controls (all of them existing now, buttons excluded) to watch.
        quiet_s: a control moved by a client is re-sent this long after the last move.
        sweep_s: every control left alone for `quiet_s` is re-sent this often.

    `run_due()` does the sending; the studio's display thread calls it every iteration.
    """

    def __init__(
        self,
        server: viser.ViserServer,
        *,
        quiet_s: float = QUIET_S,
        sweep_s: float = SWEEP_S,
    ) -> None:
        self._quiet_s = quiet_s
        self._sweep_s = sweep_s
        self._lock = threading.Lock()
        self._handles: dict[str, viser.GuiInputHandle[Any]] = {
            uuid: handle
            for uuid, handle in list(server.gui._gui_input_handle_from_uuid.items())
            if not handle._impl.is_button
        }
        self._last_move_s: dict[str, float] = {}  # uuid → the clients' last update
        self._due: set[str] = set()  # moved and not re-sent since
        self._next_sweep_s = time.monotonic() + sweep_s
        self.sent = 0
        self.sweeps = 0
        for handle in self._handles.values():
            handle.on_update(self._mark)

    def _mark(self, event: viser.GuiEvent) -> None:
        if event.client_id is None:  # set by the server: viser already sent it to everyone
            return
        uuid = event.target._impl.uuid
        with self._lock:
            self._last_move_s[uuid] = time.monotonic()
            self._due.add(uuid)

    @property
    def pending(self) -> int:
        """Controls moved by a client and not re-sent since."""
        with self._lock:
            return len(self._due)

    def run_due(self) -> None:
        """Re-send the controls that are due: quiet after a move, or all quiet ones per sweep."""
        now = time.monotonic()
        sweep = now >= self._next_sweep_s
        if sweep:
            self._next_sweep_s = now + self._sweep_s
            self.sweeps += 1
        with self._lock:
            # Between sweeps only the moved controls are looked at (this runs ~30 times a second).
            candidates = list(self._handles) if sweep else list(self._due)
            resend = [
                uuid
                for uuid in candidates
                if now - self._last_move_s.get(uuid, -math.inf) >= self._quiet_s
            ]
            self._due.difference_update(resend)
        for uuid in resend:
            handle = self._handles[uuid]
            if not handle._impl.removed:
                broadcast_value(handle)
                self.sent += 1
