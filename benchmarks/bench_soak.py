"""Soak benchmark: one Chromium page on the studio for 10 minutes.

`python -m benchmarks.bench_soak [--minutes 10] [--window-s 60]`

An in-process `Studio` on `viser.ViserServer(port=0)` plays `crowd` (`SOAK_SCENARIO`: its
agents keep the camera image changing) in real time; finished runs are restarted as a user
pressing Play would; one headless Chromium page shows the camera view with the 3-D view frozen
(its software WebGL would measure the box, not the studio) and nudges the hard-constraint α
slider every 3 s. Every second it samples the frames the page has shown (a MutationObserver on
the camera `<img>`) and this process's resident memory (`VmRSS` in /proc/self/status; the
studio runs in this process). This is the procedure of the one-minute soak test that was taken
out of CI (`git show 7697530:tests/test_soak.py`, which also has the 5-page load and the
disconnect checks).

Reported: RSS growth from the end of the warm-up to the end, and frames/s in the first and the
last window after the warm-up (and per minute), with the machine's load average (this box is
shared: a load change moves the frame rate more than the studio does). Prints a Markdown table
on stdout, progress on stderr, and writes `benchmarks/results/soak.json`; exits 1 when a limit
is not met.

Never `playwright install`: /usr/bin/chromium is used (NOTES-stack.md). The browser is closed
before the server stops (viser's stop() waits ~6 s while a client is connected).
"""

from __future__ import annotations

import argparse
import io
import logging
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from isp_studio.panels import Play
from isp_studio.server import Studio

from .common import log, machine, table, write_json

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

MAX_RSS_GROWTH_MB = 20.0
MIN_FPS_RATIO = 0.8
#: The scenario played: its agents keep moving in view, so every tick changes the camera image
#: (viser sends an image only when it changed; head_on's empty road after the pass sent none
#: for ~10 s at a time, and the frame rate then measured the scene, not the studio).
SOAK_SCENARIO = "crowd"

#: (label, folder title prefix) of the slider nudged during the soak.
ALPHA = ("alpha", "Hard constraint")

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


def pump(page: Any, predicate: Callable[[], Any], timeout_s: float = 20.0) -> Any:
    """Poll `predicate` while Playwright keeps the page's connection pumped."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise TimeoutError("condition not reached in time")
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
        page.wait_for_function(CONTROL_ID_JS, arg=list(ALPHA), timeout=90_000)
    return opened


def open_page(browser: Any, url: str) -> tuple[Any, Any]:
    """A new context with one page showing the studio; returns (context, page)."""
    return open_pages(browser, url)[0]


def alpha_id(page: Any) -> str:
    """The control id of the hard constraint's α slider."""
    control_id = pump(page, lambda: page.evaluate(CONTROL_ID_JS, list(ALPHA)))
    page.locator(f"[id='{control_id}'] [role=slider]").wait_for(timeout=20_000)
    return control_id


def soak(
    page: Any, studio: Studio, *, duration_s: float, out: io.TextIOBase | None = None
) -> dict[str, Any]:
    """Watch the camera view on `page` for `duration_s`, nudging α every few seconds.

    Returns the per-second samples `(t_s, frames shown, RSS MB)` and the ERROR records.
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
    thumb = page.locator(f"[id='{alpha_id(page)}'] [role=slider]")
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


def run(*, minutes: float, warmup_s: float, window_s: float) -> dict[str, Any]:
    """Run the soak and return the JSON-ready result."""
    import viser
    from playwright.sync_api import sync_playwright

    from isp_studio.presets import Preset, load_preset, save_preset
    from isp_studio.server import quiet_websockets

    quiet_websockets()
    info = machine()
    with tempfile.TemporaryDirectory() as folder:
        presets_dir = Path(folder)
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
            with Keeper(studio) as keeper, sync_playwright() as playwright:
                browser = playwright.chromium.launch(
                    executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS
                )
                try:
                    context, page = open_page(browser, url)
                    log(f"soak: {minutes:g} min on {url}")
                    result = soak(page, studio, duration_s=minutes * 60.0, out=sys.stderr)
                    context.close()
                finally:
                    browser.close()
                restarts = keeper.restarts
        finally:
            studio.stop()
            server.stop()
    summary = summarize(result, warmup_s=warmup_s, window_s=window_s)
    samples = result["samples"]
    per_minute = []
    for minute in range(1, int(samples[-1][0] // 60) + 1):
        start = min(samples, key=lambda s, m=minute: abs(s[0] - 60.0 * (m - 1)))
        end = min(samples, key=lambda s, m=minute: abs(s[0] - 60.0 * m))
        per_minute.append(
            {
                "minute": minute,
                "fps": (end[1] - start[1]) / (end[0] - start[0]),
                "rss_mb": end[2],
            }
        )
    return {
        "machine": info,
        "load_avg_1min_end": machine()["load_avg_1min"],
        "minutes": minutes,
        "warmup_s": warmup_s,
        "window_s": window_s,
        "runs_restarted": restarts,
        "display_frames_drawn": studio.display.frames,
        "summary": summary,
        "per_minute": per_minute,
        "samples": [{"t_s": s[0], "frames": s[1], "rss_mb": s[2]} for s in samples],
        "limits": {"max_rss_growth_mb": MAX_RSS_GROWTH_MB, "min_fps_ratio": MIN_FPS_RATIO},
    }


def report(result: dict[str, Any]) -> str:
    """The Markdown tables of a result."""
    s = result["summary"]
    window = result["window_s"]
    limits = result["limits"]
    lines = [
        f"## Soak: one page, {result['minutes']:g} min (warm-up {result['warmup_s']:g} s)",
        "",
        f"Load average {result['machine']['load_avg_1min']} at start, "
        f"{result['load_avg_1min_end']} at the end; {result['runs_restarted']} runs restarted.",
        "",
        table(
            ["measure", "value", "limit"],
            [
                ["RSS after warm-up [MB]", s["rss_warm_mb"], ""],
                ["RSS at the end [MB]", s["rss_end_mb"], ""],
                ["RSS growth [MB]", s["rss_growth_mb"], f"≤ {limits['max_rss_growth_mb']:g}"],
                ["RSS max after warm-up [MB]", s["rss_max_mb"], ""],
                [f"frames/s, first {window:g} s after warm-up", s["fps_first"], ""],
                [f"frames/s, last {window:g} s", s["fps_last"], ""],
                ["last / first", s["fps_ratio"], f"≥ {limits['min_fps_ratio']:g}"],
                ["ERROR log records", len(s["errors"]), "0"],
            ],
        ),
    ]
    if result["per_minute"]:
        rows = [[m["minute"], m["fps"], m["rss_mb"]] for m in result["per_minute"]]
        lines += ["", table(["minute", "frames/s", "RSS [MB]"], rows)]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.bench_soak", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--warmup-s", type=float, default=10.0)
    parser.add_argument(
        "--window-s",
        type=float,
        default=60.0,
        help="length of the first and last frame-rate windows",
    )
    args = parser.parse_args(argv)
    started = time.monotonic()
    result = run(minutes=args.minutes, warmup_s=args.warmup_s, window_s=args.window_s)
    path = write_json("soak", result)
    print(report(result))
    log(f"wrote {path} ({time.monotonic() - started:.0f} s)")
    s = result["summary"]
    ok = (
        s["rss_growth_mb"] <= result["limits"]["max_rss_growth_mb"]
        and s["fps_ratio"] >= result["limits"]["min_fps_ratio"]
        and not s["errors"]
    )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
