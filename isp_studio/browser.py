"""Driving the studio in real headless Chromium: what the browser tests and benchmarks share.

Debian's Chromium at `CHROMIUM`, driven by Playwright with `executable_path` (never
`playwright install`, docs/architecture.md). `live_studio()` runs an in-process studio on a free
port with a browser beside it; `soak()` and `summarize()` are the soak procedure of
`tests/test_soak.py` and `benchmarks/bench_soak.py`. Playwright is a test dependency: this
module imports it only inside `live_studio()`.

The browser is always closed before the server stops: viser's `stop()` waits ~6 s while a
client is connected.
"""

from __future__ import annotations

import contextlib
import io
import logging
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import viser

from .panels import Play
from .preset import Preset, load_preset, save_preset
from .server import Studio, quiet_websockets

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

#: The soak's limits (issue: "resident memory growth ≤ 20 MB and no drop in frame rate").
MAX_RSS_GROWTH_MB = 20.0
MIN_FPS_RATIO = 0.8
#: The scenario played: its agents keep moving in view, so every tick changes the camera image
#: (viser sends an image only when it changed; head_on's empty road after the pass sent none
#: for ~10 s at a time, and the frame rate then measured the scene, not the studio).
SOAK_SCENARIO = "crowd"

#: (label, folder title prefix) of the hard constraint's α slider.
ALPHA = ("alpha", "Hard constraint")
#: The pages' size: wide enough for the control column, the 3-D view and the views panel.
VIEWPORT = {"width": 1600, "height": 1000}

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


def rss_mb() -> float:
    """This process's resident set size, from /proc/self/status (VmRSS), in MB."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError("no VmRSS in /proc/self/status")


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


def poll(predicate: Callable[[], Any], timeout_s: float, pause: Callable[[], None]) -> Any:
    """Call `predicate` until it is truthy, `pause()` between calls; return its value, raise
    TimeoutError after `timeout_s`."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise TimeoutError("condition not reached in time")
        pause()


def pump(
    page: Any, predicate: Callable[[], Any], timeout_s: float = 20.0, *, poll_ms: float = 50.0
) -> Any:
    """`poll` every `poll_ms` while Playwright keeps the page's connection pumped."""
    return poll(predicate, timeout_s, lambda: page.wait_for_timeout(poll_ms))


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


def open_pages(browser: Any, url: str, count: int = 1) -> list[tuple[Any, Any]]:
    """`count` new contexts with one page each showing the studio, loaded in parallel.

    Returns [(context, page), ...].
    """
    opened = []
    for _ in range(count):
        context = browser.new_context(viewport=VIEWPORT)
        page = context.new_page()
        page.goto(url, wait_until="commit")
        opened.append((context, page))
    for _, page in opened:
        wait_for_studio(page)
    return opened


def close_notices(page: Any, *, settle_ms: int = 300) -> None:
    """Close viser's notifications as a user would (the "software WebGL" notice sits over the
    tab strip of a narrow page). A notice may close by itself between finding and clicking it:
    that is fine, the next round looks again."""
    from playwright.sync_api import TimeoutError as PlaywrightTimeoutError

    buttons = page.locator(".mantine-Notification-root button")
    for _ in range(10):
        if buttons.count() == 0:
            return
        with contextlib.suppress(PlaywrightTimeoutError):
            buttons.first.click(timeout=2_000)
        page.wait_for_timeout(settle_ms)


def wait_for_studio(page: Any, timeout_s: float = 90.0) -> None:
    """Wait until `page` shows the studio's controls (the hard constraint's α slider).

    Not `wait_for_selector("label")`: the first label in the DOM can be a hidden one of
    viser's, and that wait then times out although the studio is up.
    """
    page.wait_for_function(CONTROL_ID_JS, arg=list(ALPHA), timeout=timeout_s * 1e3)


def open_page(browser: Any, url: str) -> tuple[Any, Any]:
    """A new context with one page showing the studio; returns (context, page)."""
    return open_pages(browser, url)[0]


def control_id(page: Any, text: str, folder: str) -> str:
    """The id of the control labelled `text` in the folder whose title starts with `folder`."""
    found = pump(page, lambda: page.evaluate(CONTROL_ID_JS, [text, folder]))
    page.locator(f"[id='{found}']").first.wait_for(timeout=20_000)
    return found


def slider(page: Any, text: str, folder: str) -> Any:
    """The thumb (`role=slider`) of a labelled slider, as a Playwright locator."""
    return page.locator(f"[id='{control_id(page, text, folder)}'] [role=slider]")


def soak(
    page: Any, studio: Studio, *, duration_s: float, out: io.TextIOBase | None = None
) -> dict[str, Any]:
    """Watch the camera view on `page` for `duration_s`, nudging α every few seconds.

    Returns the per-second samples `(t_s, frames shown, RSS MB)` and the ERROR records.
    """
    # The 3-D view frozen (it is still rebuilt at every run start): its software WebGL render
    # loop takes most of a core on a GPU-less box (world_panel.py) and would make the page's
    # frame rate measure the box's CPU contention rather than the studio.
    rate = slider(page, "3D view [Hz]", "Simulation")
    max_hz = studio.world_panel.max_hz
    rate.focus()
    page.keyboard.press("Home")
    pump(page, lambda: rate.get_attribute("aria-valuenow") == "0")  # on the page
    pump(page, lambda: studio.world_panel.max_hz == 0.0)  # and on the server
    try:
        return _soak(page, studio, duration_s=duration_s, out=out)
    finally:
        # The rate is the studio's, not the page's: put it back for the pages that come next
        # (with the scene frozen, a page opened on a loaded 2-core box took over 20 s to show
        # its first image, or never did: why is in panels/world_panel.py).
        studio.world_panel.max_hz = max_hz


def _soak(
    page: Any, studio: Studio, *, duration_s: float, out: io.TextIOBase | None
) -> dict[str, Any]:
    page.get_by_role("tab", name="Camera").click()
    image = page.locator("img[src^='blob:']").first
    first = image.get_attribute("src")
    pump(page, lambda: image.get_attribute("src") != first)
    image.evaluate(COUNT_FRAMES_JS)
    thumb = slider(page, *ALPHA)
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


def summarize(result: dict[str, Any], *, warmup_s: float, window_s: float) -> dict[str, Any]:
    """RSS growth after the warm-up and frames/s in the first and last windows after it.

    A window's frames/s is the median of its per-second rates, not frames over the window:
    a run restart rebuilds the 3-D scene and starves the page for a second or two, and one
    such dip in the last window but not the first read as a 21 % "slow-down" (0.79) on a
    2-core box. A leak that slows every frame still moves the median.
    """
    samples = result["samples"]
    times = np.array([s[0] for s in samples], dtype=float)
    frames = np.array([s[1] for s in samples], dtype=float)
    rss = np.array([s[2] for s in samples], dtype=float)
    rates = np.diff(frames) / np.diff(times)  # over (times[i], times[i + 1]]
    ends = times[1:]

    def fps(start_s: float, stop_s: float) -> float:
        inside = rates[(ends > start_s + 1e-9) & (ends <= stop_s + 1e-9)]
        return float(np.median(inside)) if inside.size else 0.0

    end_t = float(times[-1])
    warm = int(np.argmin(np.abs(times - warmup_s)))
    fps_first = fps(times[warm], times[warm] + window_s)
    fps_last = fps(end_t - window_s, end_t)
    return {
        "duration_s": end_t,
        "rss_start_mb": float(rss[0]),
        "rss_warm_mb": float(rss[warm]),
        "rss_end_mb": float(rss[-1]),
        "rss_max_mb": float(rss[warm:].max()),
        "rss_growth_mb": float(rss[-1] - rss[warm]),
        "fps_first": fps_first,
        "fps_last": fps_last,
        "fps_ratio": fps_last / fps_first if fps_first > 0 else 0.0,
        "frames": int(frames[-1]),
        "errors": result["errors"],
    }


@dataclass
class Live:
    """A running studio with a browser beside it (see `live_studio`)."""

    browser: Any
    studio: Studio
    server: viser.ViserServer
    url: str
    keeper: Keeper
    presets_dir: Path


@contextlib.contextmanager
def live_studio(
    *, scenario: str = SOAK_SCENARIO, presets_dir: Path | None = None
) -> Iterator[Live]:
    """A studio on a free 127.0.0.1 port playing `scenario`, kept playing, and a Chromium.

    Presets live in `presets_dir` (a fresh temporary folder holding `default` if None).
    """
    from playwright.sync_api import sync_playwright

    quiet_websockets()
    with contextlib.ExitStack() as stack:
        if presets_dir is None:
            presets_dir = Path(stack.enter_context(tempfile.TemporaryDirectory()))
            save_preset(Preset(name="default", description="defaults"), presets_dir)
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        stack.callback(server.stop)
        studio = Studio(
            server,
            preset=load_preset("default", presets_dir),
            scenario=scenario,
            presets_dir=presets_dir,
            playing=True,
        )
        studio.start()
        stack.callback(studio.stop)
        keeper = stack.enter_context(Keeper(studio))
        playwright = stack.enter_context(sync_playwright())
        browser = playwright.chromium.launch(
            executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS
        )
        stack.callback(browser.close)  # runs first: before the server stops
        yield Live(
            browser=browser,
            studio=studio,
            server=server,
            url=f"http://127.0.0.1:{server.get_port()}",
            keeper=keeper,
            presets_dir=presets_dir,
        )
