"""Each viser bug of docs/viser-fixes.md reproduced on a plain viser server, and its fix.

A plain `ViserServer` is viser as released: the fixes apply per server (`viser_fixes.apply`,
`EchoReconciler`), so a server the studio did not make shows every bug. The lost-update bug
(3) lives in viser's browser client; tests/test_reliability.py's five-page load test drives it
with real Chromium pages.
"""

from __future__ import annotations

import asyncio
import threading
import time
import uuid
from collections.abc import Iterator
from typing import Any

import pytest
import viser
from viser import _messages

from isp_studio import viser_fixes
from isp_studio.viser_fixes import Applied, LoopSafeEvent


@pytest.fixture
def plain() -> Iterator[viser.ViserServer]:
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        yield server
    finally:
        server.stop()


def on_loop(server: viser.ViserServer, coroutine: Any) -> Any:
    loop = server._websock_server._broadcast_buffer.event_loop
    return asyncio.run_coroutine_threadsafe(coroutine, loop).result(timeout=10)


# ----------------------------------------------------------------------------------------------
# 1. asyncio.Event.set() from threads other than the loop's


class RecordingEvent(asyncio.Event):
    def __init__(self) -> None:
        super().__init__()
        self.set_in: set[str] = set()

    def set(self) -> None:
        self.set_in.add(threading.current_thread().name)
        super().set()


def test_bug_1_viser_sets_its_asyncio_event_from_the_calling_thread(
    plain: viser.ViserServer,
) -> None:
    buffer = plain._websock_server._broadcast_buffer
    recording = RecordingEvent()
    buffer.message_event = recording
    plain.gui.add_markdown("queued from the test's thread")
    # asyncio.Event is not thread-safe, and here it is set from this thread, not the loop's.
    assert threading.current_thread().name in recording.set_in


def _wake_latency_s(event_of: Any) -> float | None:
    """Seconds until a waiter on the loop (parked in select, nothing else scheduled) sees a
    `set()` made from another thread; None if it has not after 0.5 s."""
    loop = asyncio.new_event_loop()
    thread = threading.Thread(target=loop.run_forever, daemon=True)
    thread.start()
    try:
        event = event_of(loop)
        woke = threading.Event()

        async def wait() -> None:
            await event.wait()
            woke.set()

        asyncio.run_coroutine_threadsafe(wait(), loop)
        time.sleep(0.1)  # the waiter is parked; the loop sleeps in select
        started = time.monotonic()
        event.set()
        latency = time.monotonic() - started if woke.wait(0.5) else None
        loop.call_soon_threadsafe(lambda: None)  # wake the loop so the waiter can finish
        assert woke.wait(5)
        return latency
    finally:
        loop.call_soon_threadsafe(loop.stop)
        thread.join(5)
        loop.close()


def test_bug_1_a_plain_event_set_from_another_thread_does_not_wake_the_loop() -> None:
    assert _wake_latency_s(lambda loop: asyncio.Event()) is None


def test_fix_1_a_loop_safe_event_wakes_the_loop_at_once() -> None:
    latency = _wake_latency_s(LoopSafeEvent)
    assert latency is not None and latency < 0.5


def test_fix_1_applies_to_the_broadcast_buffer_and_to_clients_that_connect_later(
    plain: viser.ViserServer,
) -> None:
    import websockets.sync.client

    assert viser_fixes.applied_on(plain) == Applied(loop_safe_events=False, upload_limit=False)
    applied = viser_fixes.apply(plain, max_upload_bytes=10, on_refused=lambda *_: None)
    assert applied == Applied(loop_safe_events=True, upload_limit=True)
    assert viser_fixes.applied_on(plain) == applied
    with websockets.sync.client.connect(
        f"ws://127.0.0.1:{plain.get_port()}", subprotocols=[f"viser-v{viser.__version__}"]
    ) as connection:
        connection.recv(timeout=10)  # the server has set the client up and is sending
        states = list(plain._websock_server._client_state_from_id.values())
        assert len(states) == 1
        assert isinstance(states[0].message_buffer.message_event, LoopSafeEvent)
    other = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:  # per server: viser itself is left alone
        assert viser_fixes.applied_on(other) == Applied(False, False)
    finally:
        other.stop()


def test_a_fix_whose_viser_internals_are_missing_is_skipped_with_a_warning(
    plain: viser.ViserServer, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delattr(type(plain.gui), "_handle_file_transfer_part")
    with pytest.warns(viser_fixes.ViserFixSkipped, match="fix 4 .*_handle_file_transfer_part"):
        applied = viser_fixes.apply(plain, max_upload_bytes=10, on_refused=lambda *_: None)
    assert applied == Applied(loop_safe_events=True, upload_limit=False)


# ----------------------------------------------------------------------------------------------
# 2. The echo of a client's update skips that client


def _echo_of(server: viser.ViserServer, handle: Any) -> Any:
    buffer = server._websock_server._broadcast_buffer
    with buffer.buffer_lock:
        messages = list(buffer.message_from_id.values())
    (echo,) = [
        m
        for m in messages
        if isinstance(m, _messages.GuiUpdateMessage)
        and m.uuid == handle._impl.uuid
        and "value" in m.updates
    ]
    return echo


def test_bug_2_and_its_fix_the_echo_excludes_the_sender_until_it_is_broadcast_to_all(
    plain: viser.ViserServer,
) -> None:
    slider = plain.gui.add_slider("beta", min=0.0, max=10.0, step=0.5, initial_value=1.0)
    update = _messages.GuiUpdateMessage(slider._impl.uuid, {"value": 3.0})
    on_loop(plain, plain.gui._handle_gui_updates(7, update))  # client 7 moved it
    echo = _echo_of(plain, slider)
    # Client 7 never gets the server's value back: if another client's update crossed its own
    # in flight, client 7 keeps showing that other value while the server holds 3.0.
    assert (echo.updates["value"], echo.excluded_self_client) == (3.0, 7)
    viser_fixes.broadcast_value(slider)
    echo = _echo_of(plain, slider)
    assert (echo.updates["value"], echo.excluded_self_client) == (3.0, None)


def _moved(reconciler: viser_fixes.EchoReconciler, handle: Any, client_id: int) -> None:
    """What viser's callback tells the reconciler when client `client_id` moved `handle`."""
    reconciler._mark(viser.GuiEvent(None, client_id, handle))


def _value_echoes(server: viser.ViserServer, handle: Any) -> list[Any]:
    buffer = server._websock_server._broadcast_buffer
    with buffer.buffer_lock:
        messages = list(buffer.message_from_id.values())
    return [
        (m.updates["value"], m.excluded_self_client)
        for m in messages
        if isinstance(m, _messages.GuiUpdateMessage)
        and m.uuid == handle._impl.uuid
        and "value" in m.updates
    ]


def test_fix_2_a_control_one_client_moved_is_not_sent_back_to_it(
    plain: viser.ViserServer,
) -> None:
    # One client's update cannot cross another's: its own newer value may still be on its way,
    # and the server's value sent back would replace it on the page (a loaded page sent a key
    # press 0.37 s after showing it). Once quiet, nothing is re-sent, and the control is done.
    slider = plain.gui.add_slider("beta", min=0.0, max=10.0, step=0.5, initial_value=1.0)
    reconciler = viser_fixes.EchoReconciler(plain, quiet_s=0.0, idle_s=1e9)
    slider.value = 3.0  # what viser does with client 7's update before calling back
    _moved(reconciler, slider, 7)
    _moved(reconciler, slider, 7)
    assert reconciler.pending == 1
    reconciler.run_due()
    assert (reconciler.sent, reconciler.pending) == (0, 0)
    assert _value_echoes(plain, slider) == [(3.0, None)]  # the server's own set, nothing more


def test_fix_2_a_control_two_clients_moved_is_re_sent_to_every_client_once_quiet(
    plain: viser.ViserServer,
) -> None:
    slider = plain.gui.add_slider("beta", min=0.0, max=10.0, step=0.5, initial_value=1.0)
    reconciler = viser_fixes.EchoReconciler(plain, quiet_s=0.2, idle_s=1e9)
    update = _messages.GuiUpdateMessage(slider._impl.uuid, {"value": 3.0})
    on_loop(plain, plain.gui._handle_gui_updates(7, update))  # echoed to all but client 7
    _moved(reconciler, slider, 8)
    _moved(reconciler, slider, 7)
    reconciler.run_due()  # not quiet yet: a drag may be in progress
    assert (reconciler.sent, reconciler.pending) == (0, 1)
    time.sleep(0.25)
    reconciler.run_due()
    assert (reconciler.sent, reconciler.pending) == (1, 0)
    assert _value_echoes(plain, slider) == [(3.0, None)]  # now to client 7 as well


class _Clock:
    """A monotonic clock the test advances by hand."""

    def __init__(self) -> None:
        self.now_s = 100.0

    def __call__(self) -> float:
        return self.now_s


def test_fix_3_the_sweep_waits_until_no_client_moves_anything(plain: viser.ViserServer) -> None:
    # A sweep re-sends every control; while any client moves any control it waits, for the
    # same reason as above. Once the clients have been idle for idle_s, it runs.
    sliders = [
        plain.gui.add_slider(name, min=0.0, max=10.0, step=0.5, initial_value=1.0)
        for name in ("alpha", "beta")
    ]
    clock = _Clock()
    reconciler = viser_fixes.EchoReconciler(plain, quiet_s=0.0, idle_s=0.3, clock=clock)
    _moved(reconciler, sliders[0], 7)
    clock.now_s += 0.29
    reconciler.run_due()
    assert (reconciler.sweeps, reconciler.sent) == (0, 0)
    clock.now_s += 0.02
    reconciler.run_due()
    assert (reconciler.sweeps, reconciler.sent) == (1, 2)


def test_fix_3_sweeps_once_per_pause_and_again_after_an_update_that_crossed_it(
    plain: viser.ViserServer,
) -> None:
    # Nothing is re-sent before a client moves something, nor again while all stay idle: a
    # page that resumes after a long pause has no re-send to cross. An update the server gets
    # after a sweep may have crossed it (the page then shows the swept, older value after its
    # own), so it makes the next sweep due, once the clients are idle again.
    sliders = [
        plain.gui.add_slider(name, min=0.0, max=10.0, step=0.5, initial_value=1.0)
        for name in ("alpha", "beta")
    ]
    clock = _Clock()
    reconciler = viser_fixes.EchoReconciler(plain, quiet_s=0.0, idle_s=1.0, clock=clock)
    clock.now_s += 10.0
    reconciler.run_due()
    assert (reconciler.sweeps, reconciler.sent) == (0, 0)
    _moved(reconciler, sliders[1], 7)
    for _ in range(3):  # a pause of 3.6 s: one sweep, at its first check past 1 s
        clock.now_s += 1.2
        reconciler.run_due()
    assert (reconciler.sweeps, reconciler.sent) == (1, 2)
    # Client 7's update, sent as the sweep left, arrives.
    update = _messages.GuiUpdateMessage(sliders[0]._impl.uuid, {"value": 4.0})
    on_loop(plain, plain.gui._handle_gui_updates(7, update))
    _moved(reconciler, sliders[0], 7)
    assert _value_echoes(plain, sliders[0]) == [(4.0, 7)]  # to every client but 7
    clock.now_s += 0.5
    reconciler.run_due()
    assert reconciler.sweeps == 1  # not while client 7 may be moving it still
    clock.now_s += 0.6
    reconciler.run_due()
    assert (reconciler.sweeps, reconciler.sent) == (2, 4)
    assert _value_echoes(plain, sliders[0]) == [(4.0, None)]  # now to client 7 as well


# ----------------------------------------------------------------------------------------------
# 4. Uploads of any size are buffered


def _start(button: Any, size_bytes: int, part_count: int = 1) -> Any:
    return _messages.FileTransferStartUpload(
        button._impl.uuid, str(uuid.uuid4()), "big.yaml", "application/x-yaml", part_count,
        size_bytes,
    )  # fmt: skip


def test_bug_4_viser_accepts_an_upload_of_any_declared_or_received_size(
    plain: viser.ViserServer,
) -> None:
    button = plain.gui.add_upload_button("Upload")
    start = _start(button, 10**12)
    plain.gui._handle_file_transfer_start(0, start)
    assert plain.gui._current_file_upload_states[start.transfer_uuid]["total_bytes"] == 10**12
    # A client that declares 10 bytes and sends more is buffered too (viser only checks the
    # size once every part has arrived, and a client need never send the last one).
    lying = _start(button, 10, part_count=2)
    plain.gui._handle_file_transfer_start(0, lying)
    part = _messages.FileTransferPart(button._impl.uuid, lying.transfer_uuid, 0, b"x" * 128)
    plain.gui._handle_file_transfer_part(0, part)
    assert plain.gui._current_file_upload_states[lying.transfer_uuid]["transferred_bytes"] == 128


def test_fix_4_refuses_an_upload_over_the_limit_and_keeps_nothing_of_it(
    plain: viser.ViserServer,
) -> None:
    refused: list[tuple[int, str, int]] = []
    viser_fixes.apply(plain, max_upload_bytes=100, on_refused=lambda *a: refused.append(a))
    button = plain.gui.add_upload_button("Upload")
    handlers = plain.gui._websock_interface._incoming_handlers
    (start_handler,) = handlers[_messages.FileTransferStartUpload]
    (part_handler,) = handlers[_messages.FileTransferPart]
    start_handler(3, _start(button, 10**12))
    lying = _start(button, 10, part_count=2)
    start_handler(3, lying)
    part_handler(
        3, _messages.FileTransferPart(button._impl.uuid, lying.transfer_uuid, 0, b"x" * 128)
    )
    assert refused == [(3, "big.yaml", 10**12), (3, "big.yaml", 128)]
    assert plain.gui._current_file_upload_states == {}
