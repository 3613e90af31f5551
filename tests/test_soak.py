"""Load and soak in real headless Chromium against one in-process studio.

- Load: 5 pages (one browser, 5 contexts) move the same sliders at once for `LOAD_S`, the
  display at `MANY_PAGES_HZ` ("Display [Hz]", as a user with five pages on 2 cores sets it); the
  server stays up, every page ends showing the same values as the server, and nothing is
  logged at ERROR (nor printed as a traceback by viser's callback pool).
- Soak: one page for `SOAK_S` with the sim running (finished runs are restarted, as a user
  would) and a slider nudged every few seconds: the process's resident memory grows by at most
  `MAX_RSS_GROWTH_MB` after a `WARMUP_S` warm-up, and the frames the page shows per second in
  the last `WINDOW_S` are at least `MIN_FPS_RATIO` of those in the first `WINDOW_S` after the
  warm-up. `benchmarks/bench_soak.py` is the 10-minute version (`isp_studio.browser.soak`).
- Disconnect: a page closed while images stream (and while its sliders are moving) leaves no
  thread, client state or upload buffer behind (also at `MANY_PAGES_HZ`: up to 3 pages at once).

The sliders are moved from inside each page (a `setInterval` dispatching key events to the
slider thumbs), so the five renderers really act at once; the Python side only pumps
Playwright. `isp_studio.browser.live_studio` runs the studio and Chromium (Debian's, never
`playwright install`) and closes the browser before the server.
"""

from __future__ import annotations

import threading
import time
import urllib.request
from collections.abc import Iterator
from typing import Any

import pytest
import viser

from isp_studio.browser import (
    CONTROL_ID_JS,
    MAX_RSS_GROWTH_MB,
    MIN_FPS_RATIO,
    ErrorRecords,
    Live,
    live_studio,
    open_page,
    open_pages,
    pump,
    soak,
    summarize,
)
from isp_studio.server import Studio

pytest.importorskip("playwright.sync_api")

pytestmark = [pytest.mark.browser, pytest.mark.slow]

PAGES = 5
LOAD_S = 60.0
SOAK_S = 60.0
WARMUP_S = 10.0
#: The two windows compared (the first after the warm-up, the last): 20 s each, the widest the
#: 60 s soak holds. With 10 s windows the ratio was 0.78-1.03 between runs of one commit on a
#: loaded 2-core box (the crowd in view, and so each frame's cost, changes along a run).
WINDOW_S = 20.0
#: Pages that vanish at once mid-update in the disconnect test.
VANISHING_PAGES = 3
#: Each page presses a key on one of the sliders this often (ms).
MOVE_PERIOD_MS = 40
#: After the last press, every page must show the server's values within this time [s]. The
#: server re-sends every control once the pages have been idle 1 s (`viser_fixes.IDLE_S`), and
#: again after any update that reached it later (one that crossed the re-send); the rest is
#: the pages' lag:
#: on a loaded 2-core box one read of five pages' sliders took 3-8 s, and a renderer starved
#: while images stream drains its message queue seconds late (15 s was too short there once).
CONVERGE_S = 45.0
#: Each page must have pressed at least this many keys: enough to show that all five acted at
#: once. Not LOAD_S / MOVE_PERIOD_MS: a CPU-starved renderer throttles its timers (132–177
#: presses a minute were measured on a loaded 2-core box against the nominal 1500).
MIN_PRESSES = 30
#: "Display [Hz]" while several pages are open at once (the load and disconnect tests). At 30 one
#: page showing the overview made CDP's TaskDuration for its renderer grow 1.6 s a second on a
#: 2-core box without GPU, so five pages asked for about five cores: in CI one page's timer
#: pressed 28 keys in a minute, and in the next test a new page showed no image within 30 s.
#: A user with several pages on a small machine lowers the rate the same way.
MANY_PAGES_HZ = 10.0
#: The sliders the pages fight over: (label, folder title prefix). Both have an open lower
#: bound (α, β > 0), so "Home" is refused and reverted: refusals happen under load too.
SLIDERS = (("alpha", "Hard constraint"), ("beta", "Hard constraint"))

# Presses a random key on a random one of the sliders every `period` ms, until stopped or until
# the clock reads `stopAt` (epoch ms; null: no end), when it sets `window.__stopped`.
START_MOVING_JS = """
([ids, period, seed, stopAt]) => {
  let state = seed;
  const next = () => { state = (state * 1103515245 + 12345) % 2147483648; return state; };
  const keys = ["ArrowRight", "ArrowRight", "ArrowLeft", "ArrowLeft", "ArrowUp", "ArrowDown",
                "End", "Home"];
  window.__moves = 0;
  window.__stopped = false;
  window.__mover = setInterval(() => {
    if (stopAt !== null && Date.now() >= stopAt) {
      clearInterval(window.__mover);
      window.__stopped = true;
      return;
    }
    const thumb = document.querySelector(`[id='${ids[next() % ids.length]}'] [role=slider]`);
    if (!thumb) return;
    thumb.dispatchEvent(new KeyboardEvent("keydown", {key: keys[next() % keys.length],
                                                      bubbles: true, cancelable: true}));
    window.__moves++;
  }, period);
}
"""

STOPPED_JS = "() => window.__stopped ? [window.__moves] : null"

SLIDER_VALUES_JS = """
(ids) => ids.map((id) => {
  const thumb = document.querySelector(`[id='${id}'] [role=slider]`);
  return thumb ? thumb.getAttribute("aria-valuenow") : null;
})
"""


@pytest.fixture(scope="module")
def live() -> Iterator[Live]:
    with live_studio() as running:
        yield running


@pytest.fixture
def many_pages(live: Live) -> Iterator[Live]:
    """`live` with the display at `MANY_PAGES_HZ`, put back afterwards for the next test."""
    rate = live.studio.display_hz
    live.studio.display_hz = MANY_PAGES_HZ
    try:
        yield live
    finally:
        live.studio.display_hz = rate


def say(capfd: pytest.CaptureFixture[str], text: str) -> None:
    """Print the measured numbers past the capture (the test reads stderr for tracebacks)."""
    with capfd.disabled():
        print(text, flush=True)


def slider_ids(page: Any) -> list[str]:
    ids = [
        pump(page, lambda t=text, f=folder: page.evaluate(CONTROL_ID_JS, [t, f]))
        for text, folder in SLIDERS
    ]
    for control_id in ids:
        page.locator(f"[id='{control_id}'] [role=slider]").wait_for(timeout=20_000)
    return ids


def server_values(studio: Studio) -> list[float]:
    hard = studio.params.get().hard
    return [hard.alpha, hard.beta]


def served_ok(url: str) -> bool:
    with urllib.request.urlopen(url + "/", timeout=10) as response:
        return response.status == 200


def test_five_pages_moving_sliders_at_once_end_on_the_same_values(
    many_pages: Live, capfd: pytest.CaptureFixture[str]
) -> None:
    browser, studio, url = many_pages.browser, many_pages.studio, many_pages.url
    opened = open_pages(browser, url, PAGES)
    pages = [page for _, page in opened]
    try:
        ids = [slider_ids(page) for page in pages]
        ticks_before = studio.display.frames
        with ErrorRecords() as errors:
            # Every page stops itself at the same instant: stopping them one by one from here
            # took 1-3 s per page on a loaded box, while the others kept moving.
            stop_at_ms = pages[0].evaluate("() => Date.now()") + LOAD_S * 1e3
            for index, page in enumerate(pages):
                page.evaluate(
                    START_MOVING_JS, [ids[index], MOVE_PERIOD_MS, 7919 * (index + 1), stop_at_ms]
                )
            seen: set[tuple[float, float]] = set()
            while time.time() * 1e3 < stop_at_ms:
                pages[0].wait_for_timeout(500)
                seen.add(tuple(server_values(studio)))  # type: ignore[arg-type]
            moves = [pump(page, lambda page=page: page.evaluate(STOPPED_JS))[0] for page in pages]
            quiet_from = time.monotonic()
            # Quiet: every page must converge on the server's values (and so on each other's).
            final: list[list[str | None]] = []

            def converged() -> bool:
                expected = server_values(studio)
                final[:] = [page.evaluate(SLIDER_VALUES_JS, ids[i]) for i, page in enumerate(pages)]
                return all(values == [f"{v:g}" for v in expected] for values in final)

            try:
                pump(pages[0], converged, timeout_s=CONVERGE_S)
                disagreement = None
            except TimeoutError:
                disagreement = f"server {server_values(studio)}, pages {final}"
            converged_s = time.monotonic() - quiet_from
        say(
            capfd,
            f"\n{PAGES} pages pressed {sum(moves)} keys in {LOAD_S:.0f} s "
            f"({sum(moves) / LOAD_S:.0f}/s); the server saw {len(seen)} distinct (α, β); "
            f"{studio.display.frames - ticks_before} frames drawn; final {final}, "
            f"{converged_s:.1f} s after the last press",
        )
        assert min(moves) >= MIN_PRESSES, moves  # they really moved
        assert len(seen) > 10
        assert studio.sim.alive and studio.display.alive
        assert served_ok(url)
        frames = studio.sim.session.metrics.frames
        pump(pages[0], lambda: studio.sim.session.metrics.frames != frames)  # still ticking
        # Every problem at once, so that one run names all of them.
        problems = []
        if disagreement:
            problems.append(f"the pages disagree after the load: {disagreement}")
        if errors.lines():
            problems.append(f"logged at ERROR: {errors.lines()}")
        if studio.display.errors:
            problems.append(f"display errors: {studio.display.errors}")
        assert problems == []
    finally:
        for context, _ in opened:
            context.close()
    captured = capfd.readouterr()
    assert "Traceback" not in captured.err, captured.err[-3000:]


def test_one_page_for_a_minute_keeps_memory_and_frame_rate(
    live: Live, capfd: pytest.CaptureFixture[str]
) -> None:
    browser, studio, url = live.browser, live.studio, live.url
    context, page = open_page(browser, url)
    try:
        samples = soak(page, studio, duration_s=SOAK_S)
    finally:
        context.close()
    summary = summarize(samples, warmup_s=WARMUP_S, window_s=WINDOW_S)
    say(
        capfd,
        f"\nsoak {SOAK_S:.0f} s: RSS {summary['rss_warm_mb']:.1f} MB after the {WARMUP_S:.0f} s "
        f"warm-up → {summary['rss_end_mb']:.1f} MB at the end (growth "
        f"{summary['rss_growth_mb']:+.1f} MB, max {summary['rss_max_mb']:.1f}); frames/s "
        f"{summary['fps_first']:.1f} in the first {WINDOW_S:.0f} s after warm-up, "
        f"{summary['fps_last']:.1f} in the last {WINDOW_S:.0f} s (ratio "
        f"{summary['fps_ratio']:.2f}); {live.keeper.restarts} runs restarted so far",
    )
    assert summary["errors"] == []
    assert summary["fps_first"] > 1.0, "the page received almost no frames"
    assert summary["rss_growth_mb"] <= MAX_RSS_GROWTH_MB
    assert summary["fps_ratio"] >= MIN_FPS_RATIO
    captured = capfd.readouterr()
    assert "Traceback" not in captured.err, captured.err[-3000:]


def _viser_client_state(server: viser.ViserServer) -> dict[str, int]:
    """Sizes of viser's per-client bookkeeping (private, viser 1.1.1)."""
    websock = server._websock_server
    return {
        "client_states": len(websock._client_state_from_id),
        "live_connections": len(websock._live_connections),
        "broadcast_cursors": len(websock._broadcast_buffer.generator_cursors),
        "uploads": len(server.gui._current_file_upload_states),
        "connected": len(server.get_clients()),
    }


def test_a_page_closed_mid_update_leaves_no_thread_or_client_state_behind(
    many_pages: Live, capfd: pytest.CaptureFixture[str]
) -> None:
    live = many_pages
    browser, studio, server, url = live.browser, live.studio, live.server, live.url

    def connect_and_vanish(count: int) -> None:
        # The overview (the default tab) streams images: no tab switch. A click on the Camera
        # tab of the second round's pages waited past 90 s (something over the tab strip).
        opened = open_pages(browser, url, count)
        for index, (_, page) in enumerate(opened):
            image = page.locator("img[src^='blob:']").first
            for _ in range(2):  # images are streaming
                src = image.get_attribute("src")
                pump(page, lambda src=src, image=image: image.get_attribute("src") != src)
            # And updates in flight both ways.
            page.evaluate(START_MOVING_JS, [slider_ids(page), 10, 17 + index, None])
        opened[-1][1].wait_for_timeout(300)
        for context, _ in opened:
            context.close()  # gone mid-update: no goodbye

    def idle() -> dict[str, int]:
        return pump(
            live_pump,
            lambda: (
                (state := _viser_client_state(server))["connected"] == 0
                and state["client_states"] == 0
                and state
            ),
            timeout_s=15.0,
        )

    # A page kept open only to pump Playwright's connection while waiting.
    pump_context = browser.new_context()
    live_pump = pump_context.new_page()
    try:
        connect_and_vanish(2)  # warm-up: viser's callback pool may grow to serve it
        idle()
        before = {t for t in threading.enumerate() if not _pool_worker(t)}
        workers_before = sum(map(_pool_worker, threading.enumerate()))
        with ErrorRecords() as errors:
            connect_and_vanish(VANISHING_PAGES)
            state = idle()
        live_pump.wait_for_timeout(2000)
        after = {t for t in threading.enumerate() if not _pool_worker(t)}
        workers_after = sum(map(_pool_worker, threading.enumerate()))
    finally:
        pump_context.close()
    say(
        capfd,
        f"\nafter {VANISHING_PAGES} vanished clients: {len(after)} threads besides viser's pool "
        f"({len(before)} before), pool {workers_before} → {workers_after} workers, "
        f"viser client state {state}",
    )
    assert sorted(t.name for t in after - before) == []
    assert workers_after <= 32  # viser's pool is bounded (ThreadPoolExecutor(max_workers=32))
    assert state == {
        "client_states": 0,
        "live_connections": 0,
        "broadcast_cursors": 0,
        "uploads": 0,
        "connected": 0,
    }
    assert errors.lines() == []
    assert studio.sim.alive and studio.display.alive and served_ok(url)
    captured = capfd.readouterr()
    assert "Traceback" not in captured.err, captured.err[-3000:]


def _pool_worker(thread: threading.Thread) -> bool:
    return thread.name.startswith("ThreadPoolExecutor-")
