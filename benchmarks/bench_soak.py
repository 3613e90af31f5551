"""Soak benchmark: one Chromium page on the studio for 10 minutes.

`python -m benchmarks.bench_soak [--minutes 10] [--window-s 60]`

An in-process `Studio` on `viser.ViserServer(port=0)` plays `crowd` (`SOAK_SCENARIO`: its
agents keep the camera image changing) in real time; finished runs are restarted as a user
pressing Play would; one headless Chromium page shows the camera view with the 3-D view frozen
(its software WebGL would measure the box, not the studio) and nudges the hard-constraint α
slider every 3 s. Every second it samples the frames the page has shown (a MutationObserver on
the camera `<img>`) and this process's resident memory (`VmRSS` in /proc/self/status; the
studio runs in this process). The procedure is `isp_studio.browser.soak`, the one the one-minute
soak in `tests/test_soak.py` runs in CI.

Reported: RSS growth from the end of the warm-up to the end, and frames/s in the first and the
last window after the warm-up (and per minute), with the machine's load average (this box is
shared: a load change moves the frame rate more than the studio does). Prints a Markdown table
on stdout, progress on stderr, and writes `benchmarks/results/soak.json`; exits 1 when a limit
is not met.

Never `playwright install`: /usr/bin/chromium is used (docs/architecture.md). The browser is closed
before the server stops (viser's stop() waits ~6 s while a client is connected).
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

from isp_studio.browser import (
    MAX_RSS_GROWTH_MB,
    MIN_FPS_RATIO,
    live_studio,
    open_page,
    soak,
    summarize,
)

from .common import log, machine, table, write_json


def run(*, minutes: float, warmup_s: float, window_s: float) -> dict[str, Any]:
    """Run the soak and return the JSON-ready result."""
    info = machine()
    with live_studio() as live:
        context, page = open_page(live.browser, live.url)
        log(f"soak: {minutes:g} min on {live.url}")
        result = soak(page, live.studio, duration_s=minutes * 60.0, out=sys.stderr)
        context.close()
        restarts = live.keeper.restarts
        drawn = live.studio.display.frames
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
        "display_frames_drawn": drawn,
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
