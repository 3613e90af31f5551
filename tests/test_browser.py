"""The studio in a real headless Chromium (Playwright), against an in-process server.

One module-scoped studio and browser serve every test (Chromium takes seconds to start). The
browser is closed before the server stops: viser's `stop()` takes ~6 s while a client is still
connected (docs/architecture.md). Never `playwright install`: Debian's /usr/bin/chromium is used.
"""

from __future__ import annotations

import hashlib
import time
from collections import deque
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import viser
import waiting

from isp_studio.browser import (
    CHROMIUM,
    CHROMIUM_ARGS,
    CONTROL_ID_JS,
    COUNT_FRAMES_JS,
    VIEWPORT,
    close_notices,
    wait_for_studio,
)
from isp_studio.isp.params import Params
from isp_studio.panels import Play, Step, Switch
from isp_studio.preset import Preset, load_preset, save_preset
from isp_studio.server import Studio, quiet_websockets

playwright_api = pytest.importorskip("playwright.sync_api")
PlaywrightTimeout = playwright_api.TimeoutError

pytestmark = pytest.mark.browser

# Bytes of the <img> shown under the image label starting with `prefix`, as hex SHA-1.
_IMAGE_HASH_JS = """
async (prefix) => {
  for (const img of document.querySelectorAll("img")) {
    let box = img.parentElement;
    for (let i = 0; i < 4 && box && !box.textContent.trim().startsWith(prefix); i++) {
      box = box.parentElement;
    }
    if (!box || !box.textContent.trim().startsWith(prefix)) continue;
    const data = await (await fetch(img.src)).arrayBuffer();
    const digest = await crypto.subtle.digest("SHA-1", data);
    return [...new Uint8Array(digest)].map((b) => b.toString(16).padStart(2, "0")).join("");
  }
  return null;
}
"""

# Like _IMAGE_HASH_JS, for the visible image only; null while its blob is being replaced.
_VISIBLE_IMAGE_HASH_JS = _IMAGE_HASH_JS.replace(
    'for (const img of document.querySelectorAll("img")) {',
    'for (const img of document.querySelectorAll("img")) {\n'
    "    if (img.getBoundingClientRect().width === 0) continue;",
).replace(
    "const data = await (await fetch(img.src)).arrayBuffer();",
    "let data; try { data = await (await fetch(img.src)).arrayBuffer(); } catch { return null; }",
)


_COMMAND_TEXT_JS = """
() => {
  for (const p of document.querySelectorAll("p")) {
    if (p.textContent.startsWith("command")) return p.textContent;
  }
  return null;
}
"""


_PAGE: list[Any] = []  # the live page, so that waiting keeps Playwright's connection pumped
# The page's last console lines (viser's client logs its connections there), for failures.
_CONSOLE: deque[str] = deque(maxlen=20)


def _keep_console_line(message: Any) -> None:
    if not message.text.startswith("[.WebGL"):  # software WebGL's stall notes, many a second
        _CONSOLE.append(message.text)


def _pause() -> None:
    # Waiting must keep Playwright's connection pumped while a page is open.
    if _PAGE:
        _PAGE[0].wait_for_timeout(50)
    else:
        time.sleep(0.05)


def wait_until(
    predicate: Callable[[], Any],
    timeout_s: float = 15.0,
    *,
    describe: Callable[[], str] | None = None,
) -> Any:
    """`waiting.wait_until`, pumping the live page between polls."""
    return waiting.wait_until(predicate, timeout_s, pause=_pause, describe=describe)


def wait_for_value(
    thumb: Any,
    value: str,
    timeout_s: float = 15.0,
    *,
    server_side: Callable[[], str] | None = None,
) -> None:
    """Wait until the page itself shows `value` on the slider `thumb` (its aria-valuenow).

    The server has a value the page sent before the page has rendered it: read right after
    the server has it, the thumb showed the previous value (issue 12, '500' != '498.5').
    `server_side()`, if given, says in a failure what the server holds.
    """
    wait_until(
        lambda: thumb.get_attribute("aria-valuenow") == value,
        timeout_s,
        describe=lambda: (
            f"the slider shows {thumb.get_attribute('aria-valuenow')!r}, not {value!r}"
            + (f"; {server_side()}" if server_side is not None else "")
        ),
    )


def _plain(markdown: str | None) -> str:
    """Markdown or its rendered text without emphasis marks and whitespace, for comparing."""
    return "".join((markdown or "").replace("**", "").split())


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    quiet_websockets()
    presets_dir = tmp_path_factory.mktemp("presets")
    save_preset(Preset(name="default", description="defaults"), presets_dir)
    save_preset(Preset(name="sharp", params=Params().replace("hard.alpha", 40.0)), presets_dir)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    studio = Studio(
        server,
        preset=load_preset("default", presets_dir),
        scenario="head_on",
        presets_dir=presets_dir,
        playing=True,
    )
    studio.start()
    with playwright_api.sync_playwright() as playwright:
        browser = playwright.chromium.launch(
            executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS
        )
        try:
            page = browser.new_page(viewport=VIEWPORT)
            page.on("console", _keep_console_line)
            page.goto(f"http://127.0.0.1:{server.get_port()}")
            wait_for_studio(page)
            _PAGE.append(page)
            yield {"page": page, "studio": studio, "presets_dir": presets_dir}
        finally:
            _PAGE.clear()
            browser.close()  # before server.stop(): see the module docstring
            studio.stop()
            server.stop()


def _control_id(page: Any, text: str, folder: str) -> str:
    # Waited for: a folder just opened (or a panel just rebuilt) renders its labels later.
    return wait_until(
        lambda: page.evaluate(CONTROL_ID_JS, [text, folder]),
        describe=lambda: f"no control labelled {text!r} in folder {folder!r}",
    )


def _tab(page: Any, name: str) -> None:
    page.get_by_role("tab", name=name).click()


def _set_playing(page: Any, studio: Studio, playing: bool) -> None:
    """Press Play or Pause (one of the two is shown) unless already there."""
    if studio.sim.status.playing != playing:
        button = page.get_by_role("button", name="Play" if playing else "Pause", exact=True)
        try:
            button.click(timeout=30_000 if playing else 10_000)
        except PlaywrightTimeout:
            # Pause may go away before it is pressed: a run that ends pauses by itself.
            if playing or studio.sim.status.playing:
                raise
    controls = studio.sim_panel.controls
    wait_until(
        lambda: studio.sim.status.playing == playing,
        describe=lambda: (
            f"status {studio.sim.status}, Pause shown {controls['pause'].visible}, "
            f"Play shown {controls['play'].visible}"
        ),
    )


_INPUT_VALUE_JS = "(id) => { const box = document.getElementById(id); return box && box.value; }"
_OPEN_OPTIONS_JS = "() => [...document.querySelectorAll('[role=option]')].map((o) => o.textContent)"


def _select(page: Any, text: str, folder: str, option: str) -> None:
    """Choose `option` in the dropdown labelled `text`, and wait until the page shows it."""
    control = _control_id(page, text, folder)
    page.locator(f"[id='{control}']").click()
    page.get_by_role("option", name=option, exact=True).click()
    wait_until(
        lambda: page.evaluate(_INPUT_VALUE_JS, control) == option,
        describe=lambda: (
            f"the {text!r} dropdown shows {page.evaluate(_INPUT_VALUE_JS, control)!r}; "
            f"options open: {page.evaluate(_OPEN_OPTIONS_JS)}; the console's last lines: "
            f"{list(_CONSOLE)}"
        ),
    )


def _frames_per_s(page: Any, seconds: float = 5.0) -> float:
    """Frames the camera image shows per second, counted in the page over `seconds`."""
    page.evaluate("() => window.__frames = 0")
    start = time.monotonic()
    # Not time.sleep(): Playwright's sync API only pumps the browser connection while it is
    # called, and a sleeping driver was seen to starve the page (0.2 frames/s instead of 25).
    page.wait_for_timeout(seconds * 1e3)
    return page.evaluate("() => window.__frames") / (time.monotonic() - start)


def _restart(page: Any, studio: Studio) -> None:
    """Reset (a fresh run cannot reach its goal while frames are counted) and play."""
    run = studio.sim.status.run_id
    page.get_by_role("button", name="Reset", exact=True).click()
    wait_until(lambda: studio.sim.status.run_id > run)
    _set_playing(page, studio, True)


def test_views_render_and_keep_updating(live: dict[str, Any]) -> None:
    page, studio = live["page"], live["studio"]
    _tab(page, "Camera")
    _restart(page, studio)
    image = page.locator("img[src^='blob:']").first
    first = image.get_attribute("src")
    wait_until(lambda: image.get_attribute("src") != first)
    # The first seconds after loading are slow (software WebGL compiles its shaders): measure
    # the steady state.
    page.wait_for_timeout(3000)
    image.evaluate(COUNT_FRAMES_JS)
    _restart(page, studio)
    default_rate = _frames_per_s(page)
    # Freeze the 3-D view (its software rendering competes for the CPU) and count again.
    rate_slider = page.locator(
        f"[id='{_control_id(page, '3D view [Hz]', 'Simulation')}'] [role=slider]"
    )
    default_hz = rate_slider.get_attribute("aria-valuenow")
    rate_slider.focus()
    page.keyboard.press("Home")
    wait_for_value(rate_slider, "0")
    wait_until(lambda: studio.world_panel.max_hz == 0.0)  # frozen on the server too
    _restart(page, studio)
    frozen_rate = _frames_per_s(page)
    rate_slider.focus()
    for _ in range(int(float(default_hz))):  # back to the default (steps of 1 Hz), for the
        page.keyboard.press("ArrowRight")  # next tests, on the page and the server
    wait_for_value(rate_slider, default_hz)
    wait_until(lambda: studio.world_panel.max_hz == float(default_hz))
    print(
        f"\nbrowser received {default_rate:.1f} camera frames/s with the 3-D view at its "
        f"default ({default_hz} Hz), {frozen_rate:.1f} with it frozen (server: "
        f"{studio.display.frames} frames drawn, the last in {studio.display.last_draw_ms:.1f} ms)"
    )
    # Both windows must show new images; how many per second is a benchmark's question
    # (benchmarks/bench_studio.py), not a unit test's: this machine is shared and noisy.
    assert default_rate > 0
    assert frozen_rate > 0


def test_alpha_slider_changes_the_hard_field_and_the_command(live: dict[str, Any]) -> None:
    page, studio = live["page"], live["studio"]
    _tab(page, "Hard F")
    _set_playing(page, studio, False)

    def replay(steps: int = 75) -> tuple[str, str]:
        # Same seed, same steps: only the parameters differ between two replays. At tick 75 of
        # head_on the oncoming car has a finite hard cost (since τ from scale leaves the ego's
        # own motion out, ticks ~25 to 49 have none: α changed nothing at the old tick 45).
        run = studio.sim.status.run_id
        page.get_by_role("button", name="Reset", exact=True).click()
        wait_until(lambda: studio.sim.status.run_id > run)
        # The page's own reset before any step: until then its "(45 ticks)" and pictures can
        # be the last run's (the metrics table is not cleared on reset, the command line is).
        wait_until(
            lambda: "no tick yet" in (page.evaluate(_COMMAND_TEXT_JS) or ""),
            describe=lambda: f"the page's command line: {page.evaluate(_COMMAND_TEXT_JS)!r}",
        )
        for _ in range(steps):
            studio.post(Step())
        wait_until(lambda: studio.sim.session.metrics.frames == steps)
        # Tick `steps` of this run on the page: its command line and metrics come together.
        wait_until(
            lambda: (
                f"({steps} ticks)" in page.inner_text("body")
                and "no tick yet" not in (page.evaluate(_COMMAND_TEXT_JS) or "")
            )
        )
        # Its pictures render after the text (a blob per image): read the page once it shows
        # what the server sent for that tick.
        shown: dict[str, tuple[str | None, str | None]] = {}

        def page_shows_the_server() -> bool:
            shown["page"] = (
                page.evaluate(_VISIBLE_IMAGE_HASH_JS, "F = C_h"),
                page.evaluate(_COMMAND_TEXT_JS),
            )
            shown["server"] = (
                hashlib.sha1(studio.views_panel._gui_hard._data).hexdigest(),
                studio.metrics_panel.command_text,
            )
            image, command = shown["page"]
            return image == shown["server"][0] and _plain(command) == _plain(shown["server"][1])

        wait_until(
            page_shows_the_server,
            describe=lambda: f"page {shown['page']}, server {shown['server']}",
        )
        image, command = shown["page"]
        assert image is not None and command is not None
        return image, command

    before_image, before_command = replay()
    assert before_image and before_command
    slider = page.locator(f"[id='{_control_id(page, 'alpha', 'Hard constraint')}'] [role=slider]")
    slider.focus()
    started = time.monotonic()
    page.keyboard.press("End")  # α: 25 → 500, the slider's end
    wait_until(lambda: studio.params.get().hard.alpha == 500.0)
    print(f"\nslider → params snapshot: {1e3 * (time.monotonic() - started):.0f} ms")
    # Each arrow steps from the value the page shows, which can lag the one it sent: on a
    # loaded CI box three presses in a row gave 499.5, not 498.5 (each stepped from 500). A
    # user sees the slider move between presses; so does the test.
    # What the server received from the page, for a failure to say (a press shown on the page
    # and never received, or received and then overwritten).
    alpha = studio.params_panel.controls["hard.alpha"]
    received: list[tuple[float, Any, Any]] = []

    def record(event: viser.GuiEvent) -> None:
        received.append((round(time.monotonic() - started, 3), event.client_id, alpha.value))

    # The page's console: viser's client logs a message it could not send while disconnected.
    console: list[str] = []

    def log(message: Any) -> None:
        console.append(f"{round(time.monotonic() - started, 3)} {message.text}"[:200])

    def server_side() -> str:
        echoes = studio.echoes
        focus = page.evaluate("document.activeElement?.getAttribute('role')")
        return (
            f"the server: control {alpha.value!r}, α {studio.params.get().hard.alpha!r}, "
            f"updates (s, client, value) {received}; echoes sent {echoes.sent}, sweeps "
            f"{echoes.sweeps}, pending {echoes.pending}; the page's focus on "
            f"{focus!r}, its console {console[-8:]}, clients {list(studio.server.get_clients())}"
        )

    alpha.on_update(record)
    page.on("console", log)
    try:
        wait_for_value(slider, "500", server_side=server_side)
        for shown in ("499.5", "499", "498.5"):
            page.keyboard.press("ArrowLeft")
            wait_for_value(slider, shown, server_side=server_side)
    finally:
        alpha.remove_update_callback(record)
        page.remove_listener("console", log)
    wait_until(
        lambda: studio.params.get().hard.alpha == 498.5,
        describe=lambda: (
            f"the server has α {studio.params.get().hard.alpha}, the page shows "
            f"{slider.get_attribute('aria-valuenow')!r}"
        ),
    )
    wait_for_value(slider, "498.5")
    after_image, after_command = replay()
    assert after_image != before_image
    assert after_command != before_command
    # Back to the preset: the replay is deterministic, so the first picture comes back.
    page.get_by_role("button", name="Reset section").first.click()
    wait_until(lambda: studio.params.get().hard.alpha == 25.0)
    assert replay() == (before_image, before_command)
    _set_playing(page, studio, True)


def test_switch_scenario_and_reset(live: dict[str, Any]) -> None:
    page, studio = live["page"], live["studio"]
    _select(page, "scenario", "Simulation", "slalom")
    wait_until(lambda: studio.sim.session.scenario == "slalom")
    wait_until(lambda: "slalom" in page.inner_text("body"))
    run = studio.sim.status.run_id
    page.get_by_role("button", name="Reset", exact=True).click()
    wait_until(lambda: studio.sim.status.run_id == run + 1)
    assert studio.sim.session.scenario == "slalom"


def test_load_and_save_presets(live: dict[str, Any]) -> None:
    page, studio, presets_dir = live["page"], live["studio"], live["presets_dir"]
    page.get_by_text("Presets", exact=True).click()  # the folder starts collapsed
    _select(page, "preset", "Presets", "sharp")
    page.get_by_role("button", name="Load", exact=True).click()
    wait_until(lambda: studio.params.get().hard.alpha == 40.0)
    slider = page.locator(f"[id='{_control_id(page, 'alpha', 'Hard constraint')}'] [role=slider]")
    wait_for_value(slider, "40")
    # viser 1.1.1's text input does not carry the id its <label for> names (Mantine gives it
    # its own): take the input in the label's row instead.
    row = f"//label[@for='{_control_id(page, 'save as', 'Presets')}']"
    name = page.locator(
        f"xpath={row}/ancestor::div[contains(@class, 'mantine-Flex-root')][1]//input"
    )
    name.fill("from_browser")
    name.press("Enter")
    wait_until(lambda: studio.presets_panel.controls["name"].value == "from_browser")
    page.get_by_role("button", name="Save", exact=True).click()
    saved = presets_dir / "from_browser.yaml"
    wait_until(saved.exists)
    assert load_preset(str(saved)).params.hard.alpha == 40.0
    wait_until(lambda: "saved" in page.inner_text("body"))
    digest = hashlib.sha1(Path(saved).read_bytes()).hexdigest()
    # Again, without ticking "overwrite": refused, the file unchanged.
    page.get_by_role("button", name="Save", exact=True).click()
    wait_until(lambda: "exists" in page.inner_text("body"))
    assert hashlib.sha1(Path(saved).read_bytes()).hexdigest() == digest


# -- the overview (issue 16) ---------------------------------------------------------------------

# Boxes of the visible <img> elements and uPlot charts, and the viewport's size.
_VISIBLE_BOXES_JS = """
() => {
  const box = (e) => {
    const r = e.getBoundingClientRect();
    return [r.left, r.top, r.right, r.bottom];
  };
  const shown = (e) => { const r = e.getBoundingClientRect(); return r.width > 0 && r.height > 0; };
  return {
    images: [...document.querySelectorAll("img[src^='blob:']")].filter(shown).map(box),
    charts: [...document.querySelectorAll(".u-wrap")].filter(shown).map(box),
    command: [...document.querySelectorAll("p")].filter(
      (p) => p.textContent.startsWith("tick ") && shown(p)).map(box),
    viewport: [window.innerWidth, window.innerHeight],
  };
}
"""

# [x min, x max] of every shown uPlot chart (viser registers each inline chart as a testpoint).
_CHART_X_RANGES_JS = """
() => Object.values((window.__viserTestpoints || {}).uplots || {})
  .filter((t) => t.chart.root.getBoundingClientRect().width > 0)
  .map((t) => [t.chart.scales.x.min, t.chart.scales.x.max])
"""

# The text of the visible image label starting with `prefix`.
_IMAGE_LABEL_JS = """
(prefix) => {
  for (const e of document.querySelectorAll("*")) {
    if (e.children.length === 0 && e.textContent.startsWith(prefix)
        && e.getBoundingClientRect().width > 0) return e.textContent;
  }
  return null;
}
"""


def _inside(box: list[float], viewport: list[float]) -> bool:
    left, top, right, bottom = box
    return left >= 0 and top >= 0 and right <= viewport[0] and bottom <= viewport[1]


def _load(page: Any, studio: Studio, name: str) -> None:
    """Load preset `name` in the Presets folder (opened if needed)."""
    if not page.get_by_text("save as", exact=True).is_visible():
        page.get_by_text("Presets", exact=True).click()
    _select(page, "preset", "Presets", name)
    page.get_by_role("button", name="Load", exact=True).click()
    wait_until(lambda: studio.sim.status.preset == name)


def _reset_and_step(page: Any, studio: Studio, steps: int) -> None:
    """Pause, start head_on seed 0 again and step it `steps` ticks (the server has them all).

    Posted, not clicked: what these tests check comes after (the buttons have tests of their
    own).
    """
    run = studio.sim.status.run_id
    studio.post(Play(False))
    studio.post(Switch("head_on", 0, None))
    wait_until(lambda: studio.sim.status.run_id > run and not studio.sim.status.playing)
    for _ in range(steps):
        studio.post(Step())
    wait_until(lambda: studio.sim.status.tick_id == steps)


@pytest.mark.parametrize("viewport", [(1600, 1000), (1280, 800)])
def test_overview_shows_four_live_images_and_the_chart_in_the_viewport(
    live: dict[str, Any], viewport: tuple[int, int]
) -> None:
    page, studio = live["page"], live["studio"]
    page.set_viewport_size({"width": viewport[0], "height": viewport[1]})
    try:
        # viser's "software WebGL" notice sits over the tabs at 1280 px: close it as a user would.
        close_notices(page)
        _tab(page, "Overview")
        _restart(page, studio)
        boxes: dict[str, Any] = {}

        def all_inside() -> bool:
            boxes.update(page.evaluate(_VISIBLE_BOXES_JS))
            view = boxes["viewport"]
            return (
                len(boxes["images"]) >= 4
                and len(boxes["charts"]) >= 1
                and len(boxes["command"]) >= 1
                and all(_inside(b, view) for b in boxes["images"] + boxes["charts"])
                and all(_inside(b, view) for b in boxes["command"])
            )

        wait_until(all_inside, describe=lambda: f"boxes {boxes}")
        assert boxes["viewport"] == list(viewport)
        # Live: the shown images change while the sim runs.
        sources = page.evaluate(
            "() => [...document.querySelectorAll(\"img[src^='blob:']\")]"
            ".filter((e) => e.getBoundingClientRect().width > 0).map((e) => e.src)"
        )
        wait_until(
            lambda: (
                len(
                    set(sources)
                    & set(
                        page.evaluate(
                            "() => [...document.querySelectorAll(\"img[src^='blob:']\")]"
                            ".map((e) => e.src)"
                        )
                    )
                )
                < len(sources)
            )
        )
        # The chart spans the image's columns. With an automatic x scale, the page left it
        # unset (an empty chart) in 3 of 10 scratch runs of crowd paused at tick 451; this
        # flow did not show that, so it guards the fixed range rather than reproducing it.
        last_column = float(studio.params.get().camera.width_px - 1)
        wait_until(
            lambda: page.evaluate(_CHART_X_RANGES_JS) == [[0.0, last_column]],
            describe=lambda: f"chart x ranges {page.evaluate(_CHART_X_RANGES_JS)}",
        )
    finally:
        page.set_viewport_size(VIEWPORT)


def test_hold_redecides_the_same_tick_when_alpha_moves(live: dict[str, Any]) -> None:
    page, studio = live["page"], live["studio"]
    _load(page, studio, "default")  # α = 25, and the baseline "Reset section" returns to
    _tab(page, "Overview")
    # Tick 75 of head_on: the oncoming car has a finite hard cost, so α changes F.
    _reset_and_step(page, studio, 75)
    page.get_by_role("button", name="Hold frame", exact=True).click()
    wait_until(lambda: studio.sim.status.held)
    # One of the two is shown at a time, in the page too.
    wait_until(
        lambda: (
            page.get_by_role("button", name="Let go", exact=True).count() == 1
            and page.get_by_role("button", name="Hold frame", exact=True).count() == 0
        )
    )
    overview = studio.overview_panel
    wait_until(lambda: "HELD" in overview.command_text and "**tick 75**" in overview.command_text)
    hard_before = hashlib.sha1(overview.images["F"]._data).hexdigest()
    h_before = np.asarray(overview.plot.data[6]).copy()
    wait_until(lambda: page.evaluate(_VISIBLE_IMAGE_HASH_JS, "F = C_h") is not None)
    slider = page.locator(f"[id='{_control_id(page, 'alpha', 'Hard constraint')}'] [role=slider]")
    slider.focus()
    page.keyboard.press("End")  # α: 25 → 500
    wait_until(lambda: studio.params.get().hard.alpha == 500.0)
    # One frame's assignments come one after another (the images before the chart): wait for
    # both, not for the first alone (read between the two, the profile was still α = 25's).
    wait_until(
        lambda: (
            hashlib.sha1(overview.images["F"]._data).hexdigest() != hard_before
            and not np.array_equal(np.asarray(overview.plot.data[6]), h_before)
        ),
        describe=lambda: f"tick {studio.sim.status.tick_id}, {overview.command_text!r}",
    )
    # The same moment: still tick 75, held, with the new α's field and profile.
    assert studio.sim.status.tick_id == 75
    assert studio.sim.status.held
    assert studio.sim.session.metrics.frames == 75
    wait_until(
        lambda: (
            page.evaluate(_VISIBLE_IMAGE_HASH_JS, "F = C_h")
            == hashlib.sha1(overview.images["F"]._data).hexdigest()
        )
    )
    assert "tick 75 ·" in (page.evaluate(_IMAGE_LABEL_JS, "F = C_h") or "")
    page.get_by_role("button", name="Reset section").first.click()
    wait_until(lambda: studio.params.get().hard.alpha == 25.0)
    # Back to the preset's α: the held tick is decided as before.
    wait_until(lambda: hashlib.sha1(overview.images["F"]._data).hexdigest() == hard_before)
    page.get_by_role("button", name="Let go", exact=True).click()
    wait_until(lambda: not studio.sim.status.held)
    _set_playing(page, studio, True)


def test_f_star_shows_the_margin_layer_when_an_object_is_near(live: dict[str, Any]) -> None:
    page, studio = live["page"], live["studio"]
    _tab(page, "Overview")
    _reset_and_step(page, studio, 0)
    overview = studio.overview_panel
    # Step head_on until the oncoming car is near enough for its margins to widen it.
    for tick in range(1, 200):
        studio.post(Step())
        wait_until(lambda tick=tick: studio.sim.status.tick_id == tick)
        # The whole tick number: the text left by the run before (say "tick 130") contains
        # "tick 1", and its surface is not this run's.
        wait_until(lambda tick=tick: f"**tick {tick}**" in overview.command_text)
        surface = overview.last_surface
        if surface is not None and surface.margin_cols.any():
            break
    assert surface is not None and surface.margin_cols.any()
    lowered = int(np.count_nonzero(surface.margin_cols))
    wait_until(
        lambda: (
            f"margins lower {lowered} · tick {tick} ·"
            in (page.evaluate(_IMAGE_LABEL_JS, "F* ·") or "")
        ),
        describe=lambda: f"the F* label reads {page.evaluate(_IMAGE_LABEL_JS, 'F* ·')!r}",
    )
    # The strip over the band is orange over the lowered columns (the layer is drawn) ...
    image = overview.images["F*"].image
    strip = image[: surface.margin_cols.shape[0]]  # rows above the band hold the strips
    assert strip.shape[1] == surface.margin_cols.shape[0]
    orange = np.all(np.abs(image.astype(int) - (102, 58, 17)) <= 2, axis=2) | np.all(
        np.abs(image.astype(int) - (255, 146, 43)) <= 2, axis=2
    )
    assert orange[:, surface.margin_cols].any()
    # ... and toggled off, it is gone.
    page.get_by_text("hazard margins", exact=True).click()
    wait_until(lambda: not overview.layer_controls["margins"].value)
    wait_until(
        lambda: (
            not (
                np.all(
                    np.abs(overview.images["F*"].image.astype(int) - (255, 146, 43)) <= 2, axis=2
                )
                | np.all(
                    np.abs(overview.images["F*"].image.astype(int) - (102, 58, 17)) <= 2, axis=2
                )
            ).any()
        )
    )
    page.get_by_text("hazard margins", exact=True).click()
    wait_until(lambda: overview.layer_controls["margins"].value)
    _set_playing(page, studio, True)


def test_keyboard_space_plays_and_pauses_dot_steps_r_resets(live: dict[str, Any]) -> None:
    page, studio = live["page"], live["studio"]
    _restart(page, studio)  # a fresh run: one that ends would pause by itself

    def shows(name: str) -> None:
        # Space presses the one of Play and Pause the page shows (a user looks first): the
        # page may draw the sim's new state after the server has it.
        wait_until(lambda: page.get_by_role("button", name=name, exact=True).count() == 1)

    shows("Pause")
    page.locator("body").click(position={"x": 700, "y": 500})  # focus the page, not a control
    page.keyboard.press(" ")
    wait_until(lambda: not studio.sim.status.playing)
    ticks = studio.sim.status.tick_id
    page.keyboard.press(".")
    wait_until(lambda: studio.sim.status.tick_id == ticks + 1)
    run = studio.sim.status.run_id
    page.keyboard.press("r")
    wait_until(lambda: studio.sim.status.run_id == run + 1)
    shows("Play")
    page.keyboard.press(" ")
    wait_until(lambda: studio.sim.status.playing)


def test_loading_a_preset_changes_the_shown_name(live: dict[str, Any]) -> None:
    page, studio = live["page"], live["studio"]
    _tab(page, "Overview")
    if not page.get_by_text("save as", exact=True).is_visible():
        page.get_by_text("Presets", exact=True).click()
    for name in ("sharp", "default"):
        _select(page, "preset", "Presets", name)
        page.get_by_role("button", name="Load", exact=True).click()
        wait_until(lambda name=name: studio.sim.status.preset == name)
        wait_until(lambda name=name: f"preset {name}" in page.inner_text("body"))
        wait_until(
            lambda name=name: (
                studio.latest().tick is None or (studio.sim.session.metrics.preset == name)
            )
        )


def test_saving_writes_the_changed_values_and_the_chosen_regression_policy(
    live: dict[str, Any],
) -> None:
    page, studio, presets_dir = live["page"], live["studio"], live["presets_dir"]
    clients = sorted(studio.server.get_clients())  # a reconnected page has a new id
    (presets_dir / "promised.yaml").write_text(
        "schema_version: 1\nname: promised\nregression:\n"
        "  - {scenario: open_road, seed: 0, duration_s: 1.0, expect: {collisions: 0}}\n"
        "  - {scenario: open_road, seed: 0, duration_s: 1.0, expect: {reached_goal: true}}\n"
    )
    if not page.get_by_text("save as", exact=True).is_visible():
        page.get_by_text("Presets", exact=True).click()
    studio.presets_panel._refresh_choices("default")
    _select(page, "preset", "Presets", "promised")
    page.get_by_role("button", name="Load", exact=True).click()
    wait_until(lambda: studio.sim.status.preset == "promised")
    slider = page.locator(f"[id='{_control_id(page, 'alpha', 'Hard constraint')}'] [role=slider]")
    slider.focus()
    page.keyboard.press("End")
    wait_until(lambda: studio.params.get().hard.alpha == 500.0)
    row = f"//label[@for='{_control_id(page, 'save as', 'Presets')}']"
    name = page.locator(
        f"xpath={row}/ancestor::div[contains(@class, 'mantine-Flex-root')][1]//input"
    )
    # Re-measured first: a saved preset becomes the loaded one, whose block the next save uses.
    for policy, saved_as in (("re-measured by check", "tuned_checked"), ("none", "tuned_none")):
        _select(page, "regression", "Presets", policy)
        wait_until(
            lambda policy=policy: studio.presets_panel.controls["regression"].value == policy,
            describe=lambda: (
                f"the server holds {studio.presets_panel.controls['regression'].value!r}; "
                f"clients {sorted(studio.server.get_clients())} (at the start: {clients}); "
                f"the console's last lines: {list(_CONSOLE)}"
            ),
        )
        name.fill(saved_as)
        name.press("Enter")
        wait_until(lambda s=saved_as: studio.presets_panel.controls["name"].value == s)
        page.get_by_role("button", name="Save", exact=True).click()
        saved = presets_dir / f"{saved_as}.yaml"
        wait_until(saved.exists, 60.0)
        preset = load_preset(str(saved))
        assert preset.params.hard.alpha == 500.0
        if policy == "none":
            assert preset.regression == ()
            wait_until(lambda: "no regression block" in page.inner_text("body"))
        else:
            # A second of open road reaches no goal: only the collisions entry still passes.
            assert [dict(e.expect) for e in preset.regression] == [
                dict(load_preset("promised", presets_dir).regression[0].expect)
            ]
            wait_until(lambda: "1 of 2 entries" in page.inner_text("body"))
    # The saved preset is now the loaded one (α = 500): load the default back for what follows.
    _select(page, "preset", "Presets", "default")
    page.get_by_role("button", name="Load", exact=True).click()
    wait_until(lambda: studio.params.get().hard.alpha == 25.0)
