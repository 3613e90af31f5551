"""Load and soak in real headless Chromium against one in-process studio.

- Load: 5 pages (one browser, 5 contexts) move the same sliders at once for `LOAD_S`; the
  server stays up, every page ends showing the same values as the server, and nothing is
  logged at ERROR (nor printed as a traceback by viser's callback pool).
- Soak: one page for `SOAK_S` with the sim running (finished runs are restarted, as a user
  would) and a slider nudged every few seconds: the process's resident memory grows by at most
  `MAX_RSS_GROWTH_MB` after a `WARMUP_S` warm-up, and the frames the page shows per second in
  the last `WINDOW_S` are at least `MIN_FPS_RATIO` of those in the first `WINDOW_S` after the
  warm-up. `benchmarks/bench_soak.py` is the 10-minute version.
- Disconnect: a page closed while images stream (and while its sliders are moving) leaves no
  thread, client state or upload buffer behind.

The sliders are moved from inside each page (a `setInterval` dispatching key events to the
slider thumbs), so the five renderers really act at once; the Python side only pumps
Playwright. The browser is closed before the server stops (NOTES-stack.md: `stop()` takes ~6 s
while a browser is connected). Never `playwright install`: Debian's /usr/bin/chromium is used.
"""

from __future__ import annotations

import io
import logging
import threading
import time
import urllib.request
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import viser

from isp_studio.panels import Play
from isp_studio.presets import Preset, load_preset, save_preset
from isp_studio.server import Studio, quiet_websockets

playwright_api = pytest.importorskip("playwright.sync_api")

pytestmark = [pytest.mark.browser, pytest.mark.slow]

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]

PAGES = 5
LOAD_S = 60.0
SOAK_S = 60.0
WARMUP_S = 10.0
WINDOW_S = 10.0
MAX_RSS_GROWTH_MB = 20.0
MIN_FPS_RATIO = 0.8
#: Pages that vanish at once mid-update in the disconnect test.
VANISHING_PAGES = 3
#: Each page presses a key on one of the sliders this often (ms).
MOVE_PERIOD_MS = 40
#: The scenario played: its agents keep moving in view, so every tick changes the camera image
#: (viser sends an image only when it changed; head_on's empty road after the pass sent none
#: for ~10 s at a time, and the frame rate then measured the scene, not the studio).
SOAK_SCENARIO = "crowd"
#: The sliders the pages fight over: (label, folder title prefix). Both have an open lower
#: bound (α, β > 0), so "Home" is refused and reverted: refusals happen under load too.
SLIDERS = (("alpha", "Hard constraint"), ("beta", "Hard constraint"))

# The control id of a labelled parameter inside the folder whose title starts with `folder`.
CONTROL_ID_JS = """
([text, folder]) => {
  for (const label of document.querySelectorAll("label")) {
    if (label.textContent.trim().replace(" •", "") !== text) continue;
    const paper = label.closest(".mantine-Paper-root");
    const title = paper && paper.firstElementChild ? paper.firstElementChild.textContent : "";
    if (title.startsWith(folder)) return label.htmlFor;
  }
  return null;
}
"""

# Counts the frames one <img> shows: viser swaps in a new blob URL per frame.
COUNT_FRAMES_JS = """
(img) => {
  window.__frames = 0;
  let last = img.src;
  const observer = new MutationObserver(() => {
    if (img.src !== last) { last = img.src; window.__frames++; }
  });
  observer.observe(img, {attributes: true, attributeFilter: ["src"]});
}
"""

# Presses a random key on a random one of the sliders every `period` ms, until stopped.
START_MOVING_JS = """
([ids, period, seed]) => {
  let state = seed;
  const next = () => { state = (state * 1103515245 + 12345) % 2147483648; return state; };
  const keys = ["ArrowRight", "ArrowRight", "ArrowLeft", "ArrowLeft", "ArrowUp", "ArrowDown",
                "End", "Home"];
  window.__moves = 0;
  window.__mover = setInterval(() => {
    const thumb = document.querySelector(`[id='${ids[next() % ids.length]}'] [role=slider]`);
    if (!thumb) return;
    thumb.dispatchEvent(new KeyboardEvent("keydown", {key: keys[next() % keys.length],
                                                      bubbles: true, cancelable: true}));
    window.__moves++;
  }, period);
}
"""

STOP_MOVING_JS = "() => { clearInterval(window.__mover); return window.__moves; }"

SLIDER_VALUES_JS = """
(ids) => ids.map((id) => {
  const thumb = document.querySelector(`[id='${id}'] [role=slider]`);
  return thumb ? thumb.getAttribute("aria-valuenow") : null;
})
"""


def rss_mb() -> float:
    """This process's resident set size, from /proc/self/status (VmRSS), in MB."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise AssertionError("no VmRSS in /proc/self/status")


class ErrorRecords(logging.Handler):
    """Collects every record at ERROR or above on the root logger while installed."""

    def __init__(self) -> None:
        super().__init__(logging.ERROR)
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)

    def __enter__(self) -> ErrorRecords:
        logging.getLogger().addHandler(self)
        return self

    def __exit__(self, *exc: object) -> None:
        logging.getLogger().removeHandler(self)

    def lines(self) -> list[str]:
        return [f"{r.name}: {r.getMessage()}" for r in self.records]


def pump(page: Any, predicate: Callable[[], Any], timeout_s: float = 20.0) -> Any:
    """Poll `predicate` while Playwright keeps the page's connection pumped."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError("condition not reached in time")
        page.wait_for_timeout(50)


class Keeper:
    """Restarts a finished run (as a user pressing Play again would), so the sim never idles."""

    def __init__(self, studio: Studio) -> None:
        self._studio = studio
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="soak-keeper", daemon=True)
        self.restarts = 0

    def _run(self) -> None:
        while not self._stop.wait(0.25):
            status = self._studio.sim.status
            if status.done or not status.playing:
                self._studio.post(Play(True))
                self.restarts += status.done

    def __enter__(self) -> Keeper:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5)


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    quiet_websockets()
    presets_dir = tmp_path_factory.mktemp("presets")
    save_preset(Preset(name="default", description="defaults"), presets_dir)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    studio = Studio(
        server,
        preset=load_preset("default", presets_dir),
        scenario=SOAK_SCENARIO,
        presets_dir=presets_dir,
        playing=True,
    )
    studio.start()
    url = f"http://127.0.0.1:{server.get_port()}"
    try:
        with Keeper(studio) as keeper, playwright_api.sync_playwright() as playwright:
            browser = playwright.chromium.launch(
                executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS
            )
            try:
                yield {
                    "browser": browser,
                    "studio": studio,
                    "server": server,
                    "url": url,
                    "keeper": keeper,
                }
            finally:
                browser.close()  # before server.stop(): see the module docstring
    finally:
        studio.stop()
        server.stop()


def open_pages(browser: Any, url: str, count: int = 1) -> list[tuple[Any, Any]]:
    """`count` new contexts with one page each showing the studio, loaded in parallel.

    Returns [(context, page), ...].
    """
    opened = []
    for _ in range(count):
        context = browser.new_context(viewport={"width": 1600, "height": 1000})
        page = context.new_page()
        page.goto(url, wait_until="commit")
        opened.append((context, page))
    for _, page in opened:
        # Not wait_for_selector("label"): the first label in the DOM is a hidden one of viser's.
        page.wait_for_function(CONTROL_ID_JS, arg=list(SLIDERS[0]), timeout=90_000)
    return opened


def open_page(browser: Any, url: str) -> tuple[Any, Any]:
    """A new context with one page showing the studio; returns (context, page)."""
    return open_pages(browser, url)[0]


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
    live: dict[str, Any], capfd: pytest.CaptureFixture[str]
) -> None:
    browser, studio, url = live["browser"], live["studio"], live["url"]
    opened = open_pages(browser, url, PAGES)
    pages = [page for _, page in opened]
    try:
        ids = [slider_ids(page) for page in pages]
        ticks_before = studio.display.frames
        with ErrorRecords() as errors:
            for index, page in enumerate(pages):
                page.evaluate(START_MOVING_JS, [ids[index], MOVE_PERIOD_MS, 7919 * (index + 1)])
            end = time.monotonic() + LOAD_S
            seen: set[tuple[float, float]] = set()
            while time.monotonic() < end:
                pages[0].wait_for_timeout(500)
                seen.add(tuple(server_values(studio)))  # type: ignore[arg-type]
            moves = [page.evaluate(STOP_MOVING_JS) for page in pages]
            # Quiet: every page must converge on the server's values (and so on each other's).
            final: list[list[str | None]] = []

            def converged() -> bool:
                expected = server_values(studio)
                final[:] = [page.evaluate(SLIDER_VALUES_JS, ids[i]) for i, page in enumerate(pages)]
                return all(values == [f"{v:g}" for v in expected] for values in final)

            try:
                pump(pages[0], converged, timeout_s=15.0)
                disagreement = None
            except AssertionError:
                disagreement = f"server {server_values(studio)}, pages {final}"
        print(
            f"\n{PAGES} pages pressed {sum(moves)} keys in {LOAD_S:.0f} s "
            f"({sum(moves) / LOAD_S:.0f}/s); the server saw {len(seen)} distinct (α, β); "
            f"{studio.display.frames - ticks_before} frames drawn; final {final}"
        )
        assert min(moves) > LOAD_S * 1000 / MOVE_PERIOD_MS * 0.2, moves  # they really moved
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
    live: dict[str, Any], capfd: pytest.CaptureFixture[str]
) -> None:
    browser, studio, url = live["browser"], live["studio"], live["url"]
    context, page = open_page(browser, url)
    try:
        samples = soak(page, studio, duration_s=SOAK_S)
    finally:
        context.close()
    summary = summarize(samples)
    print(
        f"\nsoak {SOAK_S:.0f} s: RSS {summary['rss_warm_mb']:.1f} MB after the {WARMUP_S:.0f} s "
        f"warm-up → {summary['rss_end_mb']:.1f} MB at the end (growth "
        f"{summary['rss_growth_mb']:+.1f} MB, max {summary['rss_max_mb']:.1f}); frames/s "
        f"{summary['fps_first']:.1f} in the first {WINDOW_S:.0f} s after warm-up, "
        f"{summary['fps_last']:.1f} in the last {WINDOW_S:.0f} s (ratio "
        f"{summary['fps_ratio']:.2f}); {live['keeper'].restarts} runs restarted so far"
    )
    assert summary["errors"] == []
    assert summary["fps_first"] > 1.0, "the page received almost no frames"
    assert summary["rss_growth_mb"] <= MAX_RSS_GROWTH_MB
    assert summary["fps_ratio"] >= MIN_FPS_RATIO
    captured = capfd.readouterr()
    assert "Traceback" not in captured.err, captured.err[-3000:]


def soak(
    page: Any, studio: Studio, *, duration_s: float, out: io.TextIOBase | None = None
) -> dict[str, Any]:
    """Watch the camera view on `page` for `duration_s`, nudging α every few seconds.

    Returns the per-second samples `(t_s, frames shown, RSS MB)` and the ERROR records. Also
    used by `benchmarks/bench_soak.py`.
    """
    # The 3-D view frozen (it is still rebuilt at every run start): its software WebGL render
    # loop takes most of a core on a GPU-less box (world_panel.py) and would make the page's
    # frame rate measure the box's CPU contention rather than the studio.
    rate_id = pump(page, lambda: page.evaluate(CONTROL_ID_JS, ["3D view [Hz]", "Simulation"]))
    rate = page.locator(f"[id='{rate_id}'] [role=slider]")
    rate.focus()
    page.keyboard.press("Home")
    pump(page, lambda: rate.get_attribute("aria-valuenow") == "0")
    page.get_by_role("tab", name="Camera").click()
    image = page.locator("img[src^='blob:']").first
    first = image.get_attribute("src")
    pump(page, lambda: image.get_attribute("src") != first)
    image.evaluate(COUNT_FRAMES_JS)
    alpha_id = slider_ids(page)[0]
    thumb = page.locator(f"[id='{alpha_id}'] [role=slider]")
    samples: list[tuple[float, int, float]] = []
    with ErrorRecords() as errors:
        start = time.monotonic()
        second = 0
        while True:
            now = time.monotonic() - start
            samples.append((now, page.evaluate("() => window.__frames"), rss_mb()))
            if out is not None and second % 30 == 0:
                t, frames, rss = samples[-1]
                print(
                    f"  t={t:6.1f} s  frames={frames:6d}  RSS={rss:7.1f} MB", file=out, flush=True
                )
            if now >= duration_s:
                break
            if second % 3 == 0:  # a parameter change every 3 s: the params path soaks too
                thumb.focus()
                page.keyboard.press("ArrowRight" if second % 6 == 0 else "ArrowLeft")
            second += 1
            page.wait_for_timeout(max(0.0, (start + second - time.monotonic()) * 1e3))
    return {"samples": samples, "errors": errors.lines(), "duration_s": duration_s}


def summarize(
    result: dict[str, Any], *, warmup_s: float = WARMUP_S, window_s: float = WINDOW_S
) -> dict[str, Any]:
    """RSS growth after the warm-up and frames/s in the first and last windows after it."""
    samples = result["samples"]

    def at(t_s: float) -> tuple[float, int, float]:
        return min(samples, key=lambda s: abs(s[0] - t_s))

    end_t = samples[-1][0]
    warm = at(warmup_s)
    first_end = at(warmup_s + window_s)
    last_start = at(end_t - window_s)
    end = samples[-1]
    fps_first = (first_end[1] - warm[1]) / (first_end[0] - warm[0])
    fps_last = (end[1] - last_start[1]) / (end[0] - last_start[0])
    after_warmup = [s[2] for s in samples if s[0] >= warm[0]]
    return {
        "duration_s": end_t,
        "rss_start_mb": samples[0][2],
        "rss_warm_mb": warm[2],
        "rss_end_mb": end[2],
        "rss_max_mb": max(after_warmup),
        "rss_growth_mb": end[2] - warm[2],
        "fps_first": fps_first,
        "fps_last": fps_last,
        "fps_ratio": fps_last / fps_first if fps_first > 0 else 0.0,
        "frames": end[1],
        "errors": result["errors"],
    }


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
    live: dict[str, Any], capfd: pytest.CaptureFixture[str]
) -> None:
    browser, studio, server, url = live["browser"], live["studio"], live["server"], live["url"]

    def connect_and_vanish(count: int) -> None:
        opened = open_pages(browser, url, count)
        for index, (_, page) in enumerate(opened):
            page.get_by_role("tab", name="Camera").click()
            image = page.locator("img[src^='blob:']").first
            for _ in range(2):  # images are streaming
                src = image.get_attribute("src")
                pump(page, lambda src=src, image=image: image.get_attribute("src") != src)
            # And updates in flight both ways.
            page.evaluate(START_MOVING_JS, [slider_ids(page), 10, 17 + index])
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
    print(
        f"\nafter {VANISHING_PAGES} vanished clients: {len(after)} threads besides viser's pool "
        f"({len(before)} before), pool {workers_before} → {workers_after} workers, "
        f"viser client state {state}"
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
