"""Benchmark 4: the studio in a real headless Chromium at 640×480 with every view.

An in-process `Studio` on a `viser.ViserServer(port=0)` runs a scenario in real time; Debian's
Chromium, driven by Playwright, shows it. Measured twice (`CASES`): as the studio starts, and
with the 3-D view frozen, which shows what the browser's software WebGL costs the image views on
a machine without a GPU. Two numbers each:

- frames per second delivered: every `src` change of an `<img>` in the page is counted by a
  MutationObserver over a fixed wall-clock window; the rate of each image of the overview (the
  default tab: camera, τ, F, F*) and their median are reported; then, over a third of the
  window, the rate of the Camera tab's full-size image (detail tabs redraw at most "Detail
  tabs [Hz]" times a second while the sim plays).
- slider-to-image latency: the hard-constraint α slider is moved one step with the keyboard
  (time t0: the page's `Date.now()` when its keydown listener sees the key); the server's
  display loop records the end of every frame it draws and which α that frame's tick used; the
  latency is the time from t0 until the page's first image update after the end of the first
  frame drawn with the new α. Python's `time.time()` and the page's `Date.now()` read the same
  system clock. Also reported: from t0 to the server accepting the new value, and the same
  latency with the frame held ("Hold": the pipeline re-runs on the held frame at each change,
  so no tick has to come first).

Never `playwright install`: /usr/bin/chromium is used (docs/architecture.md). The browser is closed
before the server stops (viser's stop() waits ~6 s while a client is connected).
"""

from __future__ import annotations

import contextlib
import os
import random
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from isp_studio.browser import (
    CHROMIUM,
    CHROMIUM_ARGS,
    CONTROL_ID_JS,
    VIEWPORT,
    pump,
    wait_for_studio,
)

from .common import log, table

# Records (Date.now(), image index) for every src change of an <img>.
_RECORD_IMAGES_JS = """
() => {
  window.__imageTimes = [];
  const observer = new MutationObserver((mutations) => {
    const now = Date.now();
    for (const m of mutations) {
      if (m.target.tagName !== "IMG") continue;
      window.__imageTimes.push([now, Array.prototype.indexOf.call(document.images, m.target)]);
    }
  });
  observer.observe(document.body, {attributes: true, attributeFilter: ["src"], subtree: true});
}
"""


def available() -> str | None:
    """None if the studio can be benchmarked here, else why not."""
    if not Path(CHROMIUM).exists():
        return f"{CHROMIUM} not found"
    try:
        import playwright.sync_api  # noqa: F401

        from isp_studio import server  # noqa: F401
    except ImportError as err:
        return f"cannot import: {err}"
    return None


class _DrawLog:
    """Wraps `studio.display.draw` to log (end time, α of the drawn tick) of every frame."""

    def __init__(self, display: Any) -> None:
        self.frames: list[tuple[float, float | None]] = []
        self.draw_s: list[float] = []
        draw = display.draw

        def logged(view: Any) -> None:
            start = time.perf_counter()
            draw(view)
            self.draw_s.append(time.perf_counter() - start)
            alpha = None if view is None or view.tick is None else view.params.hard.alpha
            self.frames.append((time.time(), alpha))

        display.draw = logged  # instance attribute: the display thread looks it up per call


def _descendants_cpu_s(root_pid: int) -> float:
    """User + system CPU seconds of every live descendant process of `root_pid` (Linux /proc).

    Here: Playwright's driver and the Chromium processes it started.
    """
    parents: dict[int, int] = {}
    times: dict[int, float] = {}
    tick = os.sysconf("SC_CLK_TCK")
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as stat:
                fields = stat.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        parents[int(entry)] = int(fields[1])
        times[int(entry)] = (int(fields[11]) + int(fields[12])) / tick
    total = 0.0
    for pid in parents:
        ancestor = parents.get(pid)
        while ancestor is not None and ancestor not in (0, 1, root_pid):
            ancestor = parents.get(ancestor)
        if ancestor == root_pid:
            total += times[pid]
    return total


def _wait(page: Any, predicate: Any, what: str, timeout_s: float = 30.0) -> Any:
    """`pump` at 5 ms (fine enough for the latencies measured here); a timeout says `what`."""
    try:
        return pump(page, predicate, timeout_s, poll_ms=5.0)
    except TimeoutError as err:
        raise TimeoutError(f"{what}: {err}") from err


#: The cases measured: the studio as it starts, and with the 3-D view frozen (what the browser's
#: software WebGL costs the image views on a machine without a GPU).
CASES = (("3-D view at its default rate", None), ("3-D view frozen", 0.0))


def run(quick: bool = False) -> dict[str, Any]:
    window_s = 5.0 if quick else 15.0
    steps = 10 if quick else 40
    cases = []
    for name, scene_hz in CASES:
        log(f"studio: {name}")
        cases.append({"case": name} | _measure(scene_hz, window_s, steps))
    return {"scenario": "crowd", "size": "640x480", "window_s": window_s, "cases": cases}


def _measure(scene_hz: float | None, window_s: float, steps: int) -> dict[str, Any]:
    import viser
    from playwright.sync_api import sync_playwright

    from isp_studio.preset import Preset
    from isp_studio.server import Studio, quiet_websockets

    quiet_websockets()
    with contextlib.redirect_stdout(sys.stderr):  # viser prints its start-up box regardless
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    studio = Studio(server, preset=Preset(name="default"), scenario="crowd", playing=True)
    if scene_hz is not None:
        studio.world_panel.max_hz = scene_hz
    draws = _DrawLog(studio.display)
    studio.start()
    result: dict[str, Any] = {"scene_hz": studio.world_panel.max_hz}
    try:
        with sync_playwright() as playwright:
            browser = playwright.chromium.launch(
                executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS
            )
            try:
                page = browser.new_page(viewport=VIEWPORT)
                page.goto(f"http://127.0.0.1:{server.get_port()}")
                wait_for_studio(page)
                page.evaluate(_RECORD_IMAGES_JS)

                def first_images() -> dict[str, Any]:
                    _wait(
                        page,
                        lambda: len(page.evaluate("() => window.__imageTimes")) > 20,
                        "20 image updates",
                        timeout_s=60.0,
                    )
                    return {}

                stages = (
                    ("first images", first_images),
                    ("frame rate", lambda: _frame_rate(page, studio, draws, window_s)),
                    ("Camera tab", lambda: _detail_rate(page, studio, window_s / 3)),
                    ("slider steps", lambda: _latency(page, studio, draws, steps)),
                    ("held", lambda: _latency(page, studio, draws, steps, hold=True)),
                )
                for stage, measure in stages:
                    try:
                        result |= measure()
                    except TimeoutError as err:  # a loaded machine: report what was measured
                        result["error"] = f"{stage}: {err}"
                        break
            finally:
                browser.close()
    finally:
        studio.stop()
        with contextlib.redirect_stdout(sys.stderr):
            server.stop()
    return result


def _frame_rate(page: Any, studio: Any, draws: _DrawLog, window_s: float) -> dict[str, Any]:
    log(f"studio: counting image updates for {window_s:g} s")
    # A fresh run: crowd reaches its goal in ~27 s, and a run that ends in the window would
    # count the frames that stopped coming.
    _keep_playing(page, studio, always=True)
    page.wait_for_timeout(1000)
    page.evaluate("() => { window.__imageTimes = []; }")
    drawn_before = len(draws.frames)
    ticks_before = studio.sim.session.metrics.frames
    browser_cpu, server_cpu = _descendants_cpu_s(os.getpid()), time.process_time()
    start = time.time()
    # Not time.sleep(): Playwright's sync API only pumps the page connection while called.
    page.wait_for_timeout(window_s * 1e3)
    elapsed = time.time() - start
    browser_cpu = _descendants_cpu_s(os.getpid()) - browser_cpu
    server_cpu = time.process_time() - server_cpu
    times = page.evaluate("() => window.__imageTimes")
    per_image: dict[int, int] = {}
    for _, index in times:
        per_image[index] = per_image.get(index, 0) + 1
    rates = sorted(count / elapsed for count in per_image.values())
    return {
        "images": len(per_image),
        "image_fps": rates,
        "image_fps_median": float(np.median(rates)) if rates else 0.0,
        "image_fps_max": max(rates, default=0.0),
        "server_frames_per_s": (len(draws.frames) - drawn_before) / elapsed,
        "sim_ticks_per_s": (studio.sim.session.metrics.frames - ticks_before) / elapsed,
        "display_draw_ms_median": float(np.median(draws.draw_s[drawn_before:]) * 1e3),
        "server_cpu_cores": server_cpu / elapsed,
        "browser_cpu_cores": browser_cpu / elapsed,
        "load_avg_1min": os.getloadavg()[0],
        "sim_pipeline_ms_median": studio.sim.session.metrics.to_dict()["pipeline_ms_median"],
    }


def _keep_playing(page: Any, studio: Any, *, always: bool = False) -> bool:
    """Start the run again if it ended (the sim pauses itself), or `always`; whether it did."""
    from isp_studio.panels import Play, Reset

    status = studio.sim.status
    if not (always or status.done or not status.playing):
        return False
    studio.post(Reset())
    studio.post(Play(True))
    _wait(
        page,
        lambda: studio.sim.status.run_id > status.run_id and studio.sim.status.playing,
        "the run restarted",
    )
    return True


def _detail_rate(page: Any, studio: Any, window_s: float) -> dict[str, Any]:
    """Frames a second the Camera tab's full-size image shows (the detail tabs redraw at most
    "Detail tabs [Hz]" times a second while the sim plays), then back to the overview."""
    log(f"studio: the Camera tab for {window_s:g} s")
    # A fresh run, as for the frame rate: the last one may end within the window.
    _keep_playing(page, studio, always=True)
    page.get_by_role("tab", name="Camera").click()
    page.wait_for_timeout(1000)  # the tab's image mounts with the newest frame
    # Only the shown image counts: a tab's images stay in the page once it was opened.
    index = page.evaluate(_SHOWN_IMAGE_INDEX_JS)
    page.evaluate("() => { window.__imageTimes = []; }")
    start = time.time()
    page.wait_for_timeout(window_s * 1e3)
    elapsed = time.time() - start
    times = page.evaluate("() => window.__imageTimes")
    page.get_by_role("tab", name="Overview").click()
    page.wait_for_timeout(1000)
    shown = sum(1 for _, i in times if i == index)
    return {"detail_hz": studio.detail_hz, "detail_tab_fps": shown / elapsed}


# The index in document.images of the one image shown (hidden tabs' images have no layout).
_SHOWN_IMAGE_INDEX_JS = """
() => {
  const shown = Array.from(document.images).filter((img) => img.offsetParent !== null);
  return shown.length === 1 ? Array.prototype.indexOf.call(document.images, shown[0]) : -1;
}
"""


def _latency(
    page: Any, studio: Any, draws: _DrawLog, steps: int, *, hold: bool = False
) -> dict[str, Any]:
    """Slider → image latency over `steps` steps; with `hold`, on a held frame (the pipeline
    re-runs on it at each change instead of waiting for the next tick)."""
    from isp_studio.panels import Hold

    log(f"studio: {steps} slider steps{' with the frame held' if hold else ''}")
    if hold:
        _keep_playing(page, studio)  # hold a frame of a live run, not the end of a finished one
        studio.post(Hold(True))
        _wait(page, lambda: studio.sim.status.held, "the frame held")
    control_id = page.evaluate(CONTROL_ID_JS, ["alpha", "Hard constraint"])
    if not control_id:
        raise RuntimeError("no 'alpha' slider in the 'Hard constraint' folder")
    slider = page.locator(f"[id='{control_id}'] [role=slider]")
    slider.focus()
    page.evaluate(_RECORD_KEYS_JS)
    updates = _UpdateLog(studio.params)
    latencies, to_params = [], []
    rng = random.Random(0)
    for i in range(steps):
        page.wait_for_timeout(rng.uniform(100, 300))  # sample every phase of the 30 Hz loops
        key = "ArrowRight" if i % 2 == 0 else "ArrowLeft"
        while True:
            # Again at every press: a restarted run must not leave the keys going elsewhere.
            slider.focus()
            try:
                params_s, image_s = _one_step(page, studio, draws, updates, key, hold=hold)
                break
            except _RunEnded:  # press again: `_one_step` first restarts the run
                continue
            except _NothingChanged:  # press again: the next step may change what is shown
                continue
        to_params.append(params_s)
        latencies.append(image_s)
    if hold:
        studio.post(Hold(False))
    ms = np.asarray(latencies) * 1e3
    if hold:
        return {
            "hold_slider_to_image_ms_p50": float(np.percentile(ms, 50)),
            "hold_slider_to_image_ms_p95": float(np.percentile(ms, 95)),
            "hold_slider_to_image_ms_max": float(ms.max()),
        }
    return {
        "slider_steps": steps,
        "slider_to_image_ms_p50": float(np.percentile(ms, 50)),
        "slider_to_image_ms_p95": float(np.percentile(ms, 95)),
        "slider_to_image_ms_max": float(ms.max()),
        "slider_to_params_ms_p50": float(np.percentile(np.asarray(to_params) * 1e3, 50)),
    }


# Records Date.now() of every key event as the page receives it (capture phase, before React),
# from now on. One listener per page: a second one (each latency stage called this) logged each
# key twice.
_RECORD_KEYS_JS = """
() => {
  window.__keyTimes = [];
  if (window.__keyListener) return;
  window.__keyListener = true;
  document.addEventListener("keydown", () => window.__keyTimes.push(Date.now()), {capture: true});
}
"""


# What has the keyboard focus: tag, role and id of the element and of its parent.
_FOCUSED_JS = """
() => {
  const e = document.activeElement;
  const name = (n) => n ? `${n.tagName}[role=${n.getAttribute("role")}]#${n.id}` : "none";
  return `${name(e)} in ${name(e && e.parentElement)}`;
}
"""


class _UpdateLog:
    """Wraps `studio.params.update` to log the wall time of every accepted parameter change."""

    def __init__(self, slot: Any) -> None:
        self.times: list[float] = []
        update = slot.update

        def logged(change: Any) -> Any:
            result = update(change)
            self.times.append(time.time())
            return result

        slot.update = logged  # instance attribute: the panels look it up per call


class _RunEnded(Exception):
    """The run ended between a key press and a tick decided with its value."""


class _NothingChanged(Exception):
    """The held frame re-decided with the new value looks the same: no image to wait for.

    viser sends an image only when its pixels change, and a step of α can leave every overview
    image as it was (the benchmark once waited for one in vain)."""


def _one_step(
    page: Any, studio: Any, draws: _DrawLog, updates: _UpdateLog, key: str, *, hold: bool = False
) -> tuple[float, float]:
    """Press `key` on the focused slider; (seconds to the params snapshot, to the image).

    Both are counted from the moment the page receives the key event, not from Playwright's
    `press` call: that round trip alone took ~54 ms here with nothing else running, and a
    user's key press does not make it.
    """
    if not hold and _keep_playing(page, studio):
        page.wait_for_timeout(500)
    before = studio.params.get().hard.alpha
    images = list(studio.overview_panel.images.values()) if hold else []
    shown_before = [handle.image.copy() for handle in images]
    keys_before = page.evaluate("() => window.__keyTimes.length")
    updates_before = len(updates.times)
    page.keyboard.press(key)
    try:
        _wait(page, lambda: studio.params.get().hard.alpha != before, f"α moved by {key}")
    except TimeoutError as err:  # say where the key went (docs/viser-fixes.md, 3)
        focused = page.evaluate(_FOCUSED_JS)
        keys = page.evaluate("() => window.__keyTimes.length") - keys_before
        raise TimeoutError(f"{err} (keys seen by the page: {keys}; focus: {focused})") from err
    t0 = page.evaluate(f"() => window.__keyTimes[{keys_before}]") / 1e3
    to_params = _wait(page, lambda: updates.times[updates_before:], "the update logged")[0] - t0
    alpha = studio.params.get().hard.alpha

    def drawn_with_alpha() -> float | None:
        drawn = next((t for t, a in list(draws.frames) if t >= t0 and a == alpha), None)
        if drawn is None and not hold and studio.sim.status.done:
            raise _RunEnded  # no tick will come with this α
        return drawn

    drawn = _wait(page, drawn_with_alpha, f"a frame drawn with α = {alpha:g}")
    if hold and all(np.array_equal(a, h.image) for a, h in zip(shown_before, images, strict=True)):
        raise _NothingChanged  # a held frame is drawn once: what it shows is final
    shown = _wait(
        page,
        lambda: next(
            (t for t, _ in page.evaluate("() => window.__imageTimes") if t / 1e3 >= drawn), None
        ),
        "the page's next image",
    )
    return to_params, shown / 1e3 - t0


def report(result: dict[str, Any]) -> str:
    if "skipped" in result:
        return f"Studio: skipped ({result['skipped']})"
    header = [
        "case",
        "3-D Hz",
        "images updating",
        "frames/s in the page",
        "server frames/s",
        "draw ms",
        "sim ticks/s",
        "CPU cores: server",
        "browser",
        "slider→image p50 ms",
        "p95 ms",
        "held: p50 ms",
        "held: p95 ms",
        "slider→params p50 ms",
        "Camera tab frames/s (limit)",
    ]
    rows, notes = [], []
    nan = float("nan")
    for case in result["cases"]:
        if "error" in case:
            notes.append(f"{case['case']}: incomplete at {case['error']}")
        if "image_fps_median" not in case:
            continue
        rows.append(
            [
                case["case"],
                case["scene_hz"],
                case["images"],
                case["image_fps_median"],
                case["server_frames_per_s"],
                case["display_draw_ms_median"],
                case["sim_ticks_per_s"],
                case["server_cpu_cores"],
                case["browser_cpu_cores"],
                case.get("slider_to_image_ms_p50", nan),
                case.get("slider_to_image_ms_p95", nan),
                case.get("hold_slider_to_image_ms_p50", nan),
                case.get("hold_slider_to_image_ms_p95", nan),
                case.get("slider_to_params_ms_p50", nan),
                f"{case.get('detail_tab_fps', nan):.1f} ({case.get('detail_hz', nan):g} Hz)",
            ]
        )
    text = (
        f"Studio in Chromium ({result['scenario']}, {result['size']}, all views, "
        f"{result['window_s']:g} s window):\n" + table(header, rows)
    )
    return "\n".join([text, *notes])
