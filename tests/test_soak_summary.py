"""`isp_studio.browser.summarize` on hand-made soak samples (no browser)."""

from __future__ import annotations

from itertools import accumulate

import pytest

from isp_studio.browser import summarize


def samples(rates: list[float], rss: list[float] | None = None) -> dict[str, object]:
    """One sample a second; `rates[i]` frames arrive in second i + 1."""
    frames = [0, *accumulate(rates)]
    rss = rss if rss is not None else [100.0] * len(frames)
    rows = [(float(t), int(n), m) for t, (n, m) in enumerate(zip(frames, rss, strict=True))]
    return {"samples": rows, "errors": [], "duration_s": float(len(rates))}


def test_a_steady_page_keeps_its_rate_through_a_one_second_stall() -> None:
    # 10 frames/s throughout, except one second with none in the last window (a run restart).
    rates = [10.0] * 30
    rates[27] = 0.0
    summary = summarize(samples(rates), warmup_s=5, window_s=10)
    assert summary["fps_first"] == 10.0
    assert summary["fps_last"] == 10.0
    assert summary["fps_ratio"] == 1.0
    assert summary["frames"] == 290


def test_a_page_that_slows_down_shows_it() -> None:
    rates = [10.0] * 15 + [6.0] * 15
    summary = summarize(samples(rates), warmup_s=5, window_s=10)
    assert summary["fps_first"] == 10.0
    assert summary["fps_last"] == 6.0
    assert summary["fps_ratio"] == pytest.approx(0.6)


def test_memory_growth_is_counted_from_the_end_of_the_warm_up() -> None:
    rss = [50.0, 80.0, 100.0, 101.0, 99.0, 104.0, 103.0]
    summary = summarize(samples([5.0] * 6, rss), warmup_s=2, window_s=2)
    assert summary["rss_warm_mb"] == 100.0
    assert summary["rss_growth_mb"] == 3.0
    assert summary["rss_max_mb"] == 104.0
    assert summary["rss_start_mb"] == 50.0


def test_no_frames_at_all_is_a_zero_ratio_not_a_division_error() -> None:
    summary = summarize(samples([0.0] * 20), warmup_s=5, window_s=5)
    assert summary["fps_first"] == 0.0
    assert summary["fps_ratio"] == 0.0
