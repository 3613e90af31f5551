"""Record, stop, open the recording, scrub and see the comparison update, in a real Chromium.

The browser is closed before the server stops (viser's `stop()` waits ~6 s for a connected
client). Never `playwright install`: Debian's /usr/bin/chromium is used.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import waiting
from recorded_studio import SMALL, make_studio

from isp_studio.browser import CHROMIUM, CHROMIUM_ARGS, VIEWPORT, control_id, pump, wait_for_studio
from isp_studio.recording.reader import read_recording
from isp_studio.recording.replay import Replay
from isp_studio.server import Studio, quiet_websockets

playwright_api = pytest.importorskip("playwright.sync_api")

pytestmark = pytest.mark.browser


def _page_text(page) -> str:
    return page.evaluate("() => document.body.innerText")


def _recording_text(page) -> str:
    """The page's lines near the Record button (what a failure shows)."""
    lines = _page_text(page).splitlines()
    return " | ".join(line for line in lines if "record" in line.lower() or "saved" in line)


def test_record_stop_open_scrub_and_compare_in_chromium(tmp_path: Path) -> None:
    quiet_websockets()
    studio, server = make_studio(tmp_path / "recordings")
    try:
        with playwright_api.sync_playwright() as playwright:
            browser = playwright.chromium.launch(
                executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS
            )
            try:
                page = browser.new_page(viewport=VIEWPORT)
                page.goto(f"http://127.0.0.1:{server.get_port()}")
                wait_for_studio(page)
                _drive(page, studio, tmp_path)
            finally:
                browser.close()
    finally:
        studio.stop()
        server.stop()


def _drive(page, studio: Studio, tmp_path: Path) -> None:
    status = studio.sim
    page.get_by_role("button", name="Record", exact=True).click()
    pump(page, lambda: status.status.recording is not None)
    page.get_by_role("button", name="Play", exact=True).click()
    pump(page, lambda: status.status.recording_frames >= 60)
    try:
        page.get_by_role("button", name="Stop recording", exact=True).click(timeout=10_000)
    except playwright_api.TimeoutError:
        # It may go away before it is pressed: the run's end (at 4× speed) closes the file.
        if status.status.recorded is None:
            raise
    path = Path(pump(page, lambda: status.status.recorded))
    # The page names the saved file, and offers it for opening. The server's text first, then
    # the page's: a failure then says which of the two never had it.
    record_status = studio.recording_panel.controls["record_status"]

    def pumped() -> None:
        page.wait_for_timeout(50)

    waiting.wait_until(
        lambda: f"saved `{path.name}`" in record_status.content,
        20.0,
        pause=pumped,
        describe=lambda: (
            f"the server's text {record_status.content!r} (saved: {path.name}), status "
            f"{status.status}, display alive "
            f"{studio.display.alive}, frames drawn {studio.display.frames}, "
            f"errors {studio.display.errors}"
        ),
    )
    waiting.wait_until(
        lambda: f"saved {path.name}" in _page_text(page),
        20.0,
        pause=pumped,
        describe=lambda: (
            f"the page's Recording text {_recording_text(page)!r}, the server's "
            f"{record_status.content!r}, clients {len(studio.server.get_clients())}"
        ),
    )
    frames = len(read_recording(path).frames)

    page.get_by_role("button", name="Open recording", exact=True).click()
    pump(page, lambda: studio.replay.latest().path == str(path))
    pump(page, lambda: f"frame 1/{frames}" in _page_text(page))
    # Scrub to the end with the timeline's keyboard handle, as a user would.
    timeline = page.locator(f"[id='{control_id(page, 'frame', 'Recording')}'] [role=slider]")
    timeline.focus()
    page.keyboard.press("End")
    pump(page, lambda: f"frame {frames}/{frames}" in _page_text(page), timeout_s=30)
    pump(page, lambda: f"differing frames: 0 of {frames}" in _page_text(page), timeout_s=30)

    # Raise α to its slider's end: the comparison updates to what a headless replay counts.
    alpha = page.locator(f"[id='{control_id(page, 'alpha', 'Hard constraint')}'] [role=slider]")
    alpha.focus()
    page.keyboard.press("End")
    pump(page, lambda: studio.params.get().hard.alpha > SMALL.hard.alpha)
    pump(
        page,
        lambda: not studio.replay.latest().busy and studio.replay.latest().differing > 0,
        timeout_s=30,
    )
    expected = len(Replay(read_recording(path), studio.params.get()).run().differing)
    pattern = re.compile(rf"differing frames: {expected} of {frames}")
    pump(page, lambda: pattern.search(_page_text(page)) is not None, timeout_s=30)
    assert expected > 0
    page.get_by_role("tab", name="Replay").click()
    page.wait_for_timeout(500)
    page.screenshot(path=str(tmp_path / "replay.png"))
    print(f"\nscreenshot: {tmp_path / 'replay.png'}")
    assert studio.display.errors == ()
