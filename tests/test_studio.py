"""Smoke tests of the studio's panels and threads with a real viser server (no browser).

Each test builds the studio on `ViserServer(host="127.0.0.1", port=0)` with a temporary presets
folder, drives it through the same paths the browser uses (handle values, which run the
callbacks synchronously; posted commands), and stops it, checking that no thread is left.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import cv2
import numpy as np
import pytest
import viser
from waiting import wait_until

from isp_studio import render
from isp_studio.isp.params import Params, declarations
from isp_studio.panels import Hold, Play, Reset, SetPreset, SetSpeed, Step, Switch, control_kind
from isp_studio.panels.commands import LatestSlot, ParamsSlot
from isp_studio.panels.params_panel import CHANGED_MARK, SLIDER_MAX_STEPS
from isp_studio.panels.views_panel import DetailGate
from isp_studio.preset import Preset, load_preset, save_preset
from isp_studio.runtime import Session, Tick
from isp_studio.server import (
    DISPLAY_MAX_HZ,
    DISPLAY_MIN_HZ,
    DisplayLoop,
    Studio,
    quiet_websockets,
)
from isp_studio.surface import (
    CAUSE_EDGE_MEMORY,
    CAUSE_FINITE,
    LAYER_RGB,
    crop_rows,
    decision_surface,
)

quiet_websockets()


@pytest.fixture
def presets_dir(tmp_path: Path) -> Path:
    folder = tmp_path / "presets"
    folder.mkdir()
    save_preset(Preset(name="default", description="defaults"), folder)
    return folder


@pytest.fixture
def studio(presets_dir: Path) -> Iterator[Studio]:
    before = set(threading.enumerate())
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    preset = load_preset("default", presets_dir)
    built = Studio(
        server, preset=preset, scenario="head_on", presets_dir=presets_dir, playing=False
    )
    try:
        yield built
    finally:
        built.stop()
        server.stop()
    assert not built.sim.alive and not built.display.alive
    # viser's own threads wind down asynchronously after stop(); give them a moment.
    wait_until(lambda: set(threading.enumerate()) <= before, timeout_s=5.0)


def _ticks(studio: Studio) -> int:
    return studio.sim.session.metrics.frames


def test_the_started_studio_runs_opencv_on_one_thread(studio: Studio) -> None:
    """OpenCV's pool split every small call over the cores the browser needs (server.py)."""
    before = cv2.getNumThreads()
    cv2.setNumThreads(2)
    try:
        studio.start()
        assert cv2.getNumThreads() == 1
    finally:
        cv2.setNumThreads(before)


# -- parameters ------------------------------------------------------------------------------


def test_every_declaration_has_a_control_of_the_right_kind(studio: Studio) -> None:
    controls = studio.params_panel.controls
    leaves = declarations()
    assert set(controls) == {leaf.path for leaf in leaves}
    kinds = {
        "slider": viser.GuiSliderHandle,
        "number": viser.GuiNumberHandle,
        "dropdown": viser.GuiDropdownHandle,
        "checkbox": viser.GuiCheckboxHandle,
    }
    for leaf in leaves:
        handle, spec, kind = controls[leaf.path], leaf.spec, control_kind(leaf)
        assert isinstance(handle, kinds[kind]), leaf.path
        assert spec.help in handle.hint, leaf.path
        if spec.unit:
            assert f"[{spec.unit}]" in handle.label, leaf.path
        if kind == "dropdown":
            assert tuple(handle.options) == spec.choices
            continue
        assert handle.min == spec.lo and handle.max == spec.hi, leaf.path
        assert handle.step == pytest.approx(spec.step), leaf.path
        assert type(handle.value) is leaf.kind, leaf.path
        steps = (spec.hi - spec.lo) / spec.step
        assert (kind == "slider") == (steps <= SLIDER_MAX_STEPS), leaf.path
    # The rule in practice: C_h's α is a slider; the generic ±1000 ranges are number inputs.
    assert control_kind(next(x for x in leaves if x.path == "hard.alpha")) == "slider"
    assert control_kind(next(x for x in leaves if x.path == "soft.range_min")) == "number"


def test_a_change_swaps_the_snapshot_and_the_next_tick_uses_it(studio: Studio) -> None:
    studio.sim.start()
    alpha = studio.params_panel.controls["hard.alpha"]
    alpha.value = 30.5
    assert studio.params.get().hard.alpha == 30.5
    assert studio.sim.session.params.hard.alpha == 25.0  # nothing ticked yet
    studio.post(Step())
    wait_until(lambda: _ticks(studio) == 1)
    assert studio.sim.session.params.hard.alpha == 30.5
    wait_until(lambda: studio.latest().tick is not None)
    assert studio.latest().params.hard.alpha == 30.5
    studio.display.draw(None)  # parameter watchers run even without a tick
    assert CHANGED_MARK in alpha.label
    assert "1 changed" in studio.params_panel.summary_text
    studio.params_panel.reset("hard")
    assert studio.params.get().hard.alpha == 25.0
    assert alpha.value == 25.0


def test_an_invalid_value_is_refused_and_the_last_good_value_kept(studio: Studio) -> None:
    before = studio.params.get()
    range_min = studio.params_panel.controls["hard.range_min"]
    range_min.value = 5.0  # above range_max = 1.5: breaks a cross-field rule
    assert studio.params.get() is before
    assert range_min.value == 0.0
    assert "range_min" in (studio.params_panel.error_text or "")
    alpha = studio.params_panel.controls["hard.alpha"]
    alpha.value = 0.0  # the slider's end, but the declaration says alpha > 0
    assert studio.params.get() is before
    assert alpha.value == 25.0
    assert "alpha" in (studio.params_panel.error_text or "")
    alpha.value = 26.0
    assert studio.params_panel.error_text is None
    assert studio.params.get().hard.alpha == 26.0


def test_concurrent_changes_are_not_lost(studio: Studio) -> None:
    controls = studio.params_panel.controls
    values = {"hard.alpha": 31.0, "hard.beta": 1.5, "control.k_p": 2.0, "vehicle.radius_m": 0.6}
    threads = [
        threading.Thread(target=setattr, args=(controls[p], "value", v)) for p, v in values.items()
    ]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    flat = studio.params.get().flat()
    assert {p: flat[p] for p in values} == values


# -- sim commands ----------------------------------------------------------------------------


def test_step_reset_and_switch_go_through_the_command_queue(studio: Studio) -> None:
    studio.sim.start()
    studio.post(Step())
    studio.post(Step())
    wait_until(lambda: _ticks(studio) == 2)
    first = studio.sim.session
    studio.post(Reset())
    wait_until(lambda: studio.sim.session is not first)
    assert _ticks(studio) == 0 and studio.sim.session.scenario == "head_on"
    studio.post(Switch("slalom", 3, None))
    wait_until(lambda: studio.sim.session.scenario == "slalom")
    assert studio.sim.session.seed == 3
    # The scenario dropdown posts a switch (and picks the scenario's default agent count).
    studio.sim_panel.controls["scenario"].value = "crowd"
    wait_until(lambda: studio.sim.session.scenario == "crowd")
    assert studio.sim.session.agents == 50
    assert studio.sim.status.run_id == 3
    # A bad switch keeps the running session and reports the error.
    crowd = studio.sim.session
    studio.post(Switch("crowd", 0, 100_000))
    wait_until(lambda: studio.sim.status.error is not None)
    assert studio.sim.session is crowd


def test_play_pause_and_speed(studio: Studio) -> None:
    studio.sim.start()
    studio.post(SetSpeed(2.0))
    studio.post(Play(True))
    wait_until(lambda: _ticks(studio) >= 10)
    assert studio.sim.status.playing and studio.sim.status.speed == 2.0
    studio.post(Play(False))
    wait_until(lambda: not studio.sim.status.playing)
    paused_at = _ticks(studio)
    time.sleep(0.2)
    assert _ticks(studio) == paused_at
    studio.post(SetSpeed(100.0))
    wait_until(lambda: studio.sim.status.speed == 4.0)


def test_a_failing_tick_pauses_the_sim_and_is_shown(studio: Studio) -> None:
    session = studio.sim.session

    def broken_tick() -> None:
        raise RuntimeError("boom in the pipeline")

    session.tick = broken_tick  # type: ignore[method-assign]
    studio.sim.start()
    studio.post(Play(True))
    wait_until(lambda: studio.sim.status.error is not None)
    assert "boom in the pipeline" in studio.sim.status.error
    assert not studio.sim.status.playing
    studio.display.draw(studio.latest())
    assert "boom in the pipeline" in studio.sim_panel.status_text
    studio.post(Reset())
    studio.post(Step())
    wait_until(lambda: _ticks(studio) == 1)
    assert studio.sim.status.error is None


# -- display ---------------------------------------------------------------------------------


def test_the_display_draws_ticks_without_error(studio: Studio) -> None:
    studio.sim.start()
    studio.display.draw(studio.latest())  # no tick yet: placeholders
    for scenario in ("head_on", "crowd", "cul_de_sac"):
        studio.post(Switch(scenario, 0, None))
        for _ in range(3):
            studio.post(Step())
        wait_until(lambda s=scenario: studio.sim.session.scenario == s and _ticks(studio) == 3)
        wait_until(lambda: studio.latest().tick is not None)
        studio.display.draw(studio.latest())
    assert studio.display.errors == ()
    assert studio.display.frames == 4
    assert "command" in studio.metrics_panel.command_text


def test_the_display_thread_runs_and_stops(studio: Studio) -> None:
    studio.start()
    studio.post(Play(True))
    wait_until(lambda: studio.display.frames >= 5)
    assert studio.display.errors == ()


def test_neg_inf_gets_its_own_colour_and_never_the_colormap_end() -> None:
    values = np.array([[-np.inf, -5.0, 0.0, 5.0]], dtype=np.float32)
    rgb, value_range = render.scalar_image(values, render.POTENTIAL_LUT)
    assert value_range == (-5.0, 5.0)
    assert tuple(rgb[0, 0]) == render.NEG_INF_RGB
    assert tuple(rgb[0, 1]) == tuple(render.POTENTIAL_LUT[1, 0])  # finite min: first colour
    assert tuple(rgb[0, 3]) == tuple(render.POTENTIAL_LUT[255, 0])
    assert all(tuple(c) != render.NEG_INF_RGB for c in rgb[0, 1:])
    assert tuple(render.symlog(np.array([-np.inf, -9.0, 0.0, 99.0]))) == pytest.approx(
        (-math.inf, -1.0, 0.0, 2.0)
    )
    labels = np.array([[0, 1], [2, 1]], dtype=np.uint16)
    table = np.array([[1, 2, 3], [4, 5, 6], [7, 8, 9]], dtype=np.uint8)
    assert np.array_equal(render.gather(table, labels), table[labels])


# -- presets ---------------------------------------------------------------------------------


def test_save_refuses_overwrite_without_confirmation(studio: Studio, presets_dir: Path) -> None:
    panel = studio.presets_panel
    target = presets_dir / "default.yaml"
    original = target.read_text()
    studio.params_panel.controls["hard.alpha"].value = 40.0
    panel.controls["name"].value = "default"
    assert panel.save() is None
    assert "exists" in panel.status_text
    assert target.read_text() == original
    panel.controls["overwrite"].value = True
    assert panel.save() == target
    assert load_preset("default", presets_dir).params.hard.alpha == 40.0
    assert panel.controls["overwrite"].value is False  # the confirmation is for one save
    panel.controls["name"].value = "tuned"
    assert panel.save() == presets_dir / "tuned.yaml"
    assert sorted(p.name for p in presets_dir.iterdir()) == ["default.yaml", "tuned.yaml"]
    panel.controls["name"].value = "../escape"
    assert panel.save() is None
    assert "name" in panel.status_text


def test_load_applies_values_and_the_diff_shows_old_to_new(
    studio: Studio, presets_dir: Path
) -> None:
    save_preset(Preset(name="sharp", params=Params().replace("hard.alpha", 40.0)), presets_dir)
    panel = studio.presets_panel
    assert panel.load("sharp") is not None
    assert studio.params.get().hard.alpha == 40.0
    assert studio.params_panel.controls["hard.alpha"].value == 40.0
    studio.params_panel.controls["hard.alpha"].value = 45.0
    studio.params_panel.controls["control.band_reduce"].value = "mean"
    studio.display.draw(None)
    assert "hard.alpha: 40 → 45" in panel.diff_text
    assert "control.band_reduce: min → mean" in panel.diff_text
    assert panel.load("missing") is None
    assert "missing" in panel.status_text
    assert studio.params.get().hard.alpha == 45.0  # a failed load keeps the current state


def test_upload_is_validated_and_a_bad_file_keeps_the_state(studio: Studio) -> None:
    panel = studio.presets_panel
    before = studio.params.get()
    assert panel.upload("bad.yaml", b"schema_version: 1\nhard: {alpha: -1}\n") is None
    assert "hard.alpha" in panel.status_text
    assert panel.upload("huge.yaml", b"#" * (300 * 1024)) is None
    assert "limit" in panel.status_text
    assert studio.params.get() is before
    good = b"schema_version: 1\nhard: {alpha: 12.5}\n"
    preset = panel.upload("mine.yaml", good)
    assert preset is not None and preset.name == "mine"
    assert studio.params.get().hard.alpha == 12.5
    assert "hard:" in panel.current_yaml()


class _RecordingClient:
    """Stands in for a viser ClientHandle: records downloads and notifications."""

    def __init__(self) -> None:
        self.downloads: list[tuple[str, bytes]] = []
        self.notifications: list[str] = []

    def send_file_download(self, filename: str, content: bytes) -> None:
        self.downloads.append((filename, content))

    def add_notification(self, title: str, body: str, **_: object) -> None:
        self.notifications.append(f"{title}: {body}")


def test_download_sends_the_current_values_as_a_preset_file(studio: Studio) -> None:
    studio.params_panel.controls["hard.beta"].value = 2.0
    client = _RecordingClient()
    studio.presets_panel._download(client)  # what the Download button's callback runs
    ((filename, content),) = client.downloads
    assert filename == "default.yaml"
    from isp_studio.preset import preset_from_text

    assert preset_from_text(content, filename).params == studio.params.get()


def test_panels_never_touch_pymunk_or_the_world() -> None:
    import isp_studio.panels as panels

    forbidden = re.compile(
        r"^\s*(import|from)\s+pymunk|^\s*from\s+\.\.(runtime|sim2d)\s+import\s+.*"
        r"(Session|World\b|make_world)|\.world\.|\.step\(|\.tick\(",
        re.MULTILINE,
    )
    for path in Path(panels.__file__).parent.glob("*.py"):
        assert not forbidden.search(path.read_text(encoding="utf-8")), path.name


# -- the process -----------------------------------------------------------------------------


def _serve(tmp_path: Path) -> subprocess.Popen[str]:
    """`isp-studio serve` on 0.0.0.0 (a warning) and a free port, once it says it is serving."""
    preset_file = tmp_path / "p.yaml"
    preset_file.write_text("schema_version: 1\n")
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "isp_studio.cli",
            "serve",
            "--preset",
            str(preset_file),
            "--host",
            "0.0.0.0",
            "--port",
            "0",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    assert process.stdout is not None
    line = ""
    deadline = time.monotonic() + 30.0
    while "serving on" not in line and time.monotonic() < deadline:
        line = process.stdout.readline()
        if not line and process.poll() is not None:
            break
    assert "serving on http://127.0.0.1:" in line
    return process


def _stopped(process: subprocess.Popen[str], timeout_s: float = 15.0) -> tuple[int, str]:
    """SIGTERM, then the exit code and stderr. A studio still running after `timeout_s` fails
    the test with every thread's stack (its SIGUSR1 dump), so the hang says where it waits."""
    process.send_signal(signal.SIGTERM)
    try:
        code = process.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        process.send_signal(signal.SIGUSR1)
        time.sleep(2.0)
        process.kill()
        _, err = process.communicate()
        raise AssertionError(
            f"no exit {timeout_s:g} s after SIGTERM; its threads:\n{err}"
        ) from None
    _, err = process.communicate()
    return code, err


def test_serve_prints_the_url_warns_off_localhost_and_stops_on_sigterm(tmp_path: Path) -> None:
    process = _serve(tmp_path)
    try:
        code, err = _stopped(process)
        assert code == 0
        assert "warning: binding 0.0.0.0" in err
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate()


def test_sigusr1_prints_every_threads_stack_and_the_studio_goes_on(tmp_path: Path) -> None:
    process = _serve(tmp_path)
    try:
        process.send_signal(signal.SIGUSR1)
        time.sleep(1.0)
        assert process.poll() is None  # still serving
        code, err = _stopped(process)
        assert code == 0
        # faulthandler's dump: a header per thread, the main one waiting in serve().
        assert err.count("most recent call first") >= 3
        assert "in serve" in err
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate()


# -- the overview: one moment, Hold, the decision surface, the preset in effect (issue 16) ------


def _head_on_tick(ticks: int) -> tuple[Session, Tick]:
    session = Session(Params(), "head_on", 0, full=True)
    tick = None
    for _ in range(ticks):
        tick = session.tick()
    assert tick is not None
    return session, tick


def test_redecide_with_the_same_params_repeats_the_tick_and_steps_nothing() -> None:
    session, tick = _head_on_tick(75)
    pose, frames = session.world.snapshot().ego_pose, session.metrics.frames
    again = session.redecide(session.params)
    assert again.frame is tick.frame and again.metrics is tick.metrics
    assert again.command == tick.command
    np.testing.assert_array_equal(again.output.decision.h_profile, tick.output.decision.h_profile)
    assert session.world.snapshot().ego_pose == pose and session.metrics.frames == frames
    assert session.last is tick
    # Another α decides the same frame differently (tick 75: the car has a finite cost).
    sharper = session.redecide(session.params.replace("hard.alpha", 500.0))
    assert not np.array_equal(sharper.output.hard_potential, tick.output.hard_potential)
    assert session.metrics.frames == frames


def test_redecide_refuses_before_the_first_tick() -> None:
    with pytest.raises(RuntimeError, match="no tick"):
        Session(Params(), "head_on", 0).redecide(Params())


def test_decision_surface_stages_are_the_pipelines_own() -> None:
    _, tick = _head_on_tick(120)
    params = Params()
    surface = decision_surface(tick, params)
    cset, decision = tick.output.control_set, tick.output.decision
    np.testing.assert_array_equal(surface.margins, cset.band_potential)
    np.testing.assert_array_equal(surface.edge, cset.eroded_potential)
    np.testing.assert_array_equal(surface.h, decision.h_profile)
    # Without edge memory, the recomputed erosion is the pipeline's eroded profile.
    assert tick.output.state.edge_hold_s == (0.0, 0.0)
    np.testing.assert_allclose(surface.eroded, cset.eroded_potential, rtol=1e-6)
    # Every -inf column of H has a cause, every finite one none.
    assert np.array_equal(surface.cause != CAUSE_FINITE, np.isneginf(surface.h))
    # The car ahead is widened by its margins at tick 120.
    assert surface.margin_cols.any()
    assert not surface.margin_cols[np.isneginf(surface.yaw)].any()


def test_decision_surface_names_the_edge_memory_for_held_columns() -> None:
    _, tick = _head_on_tick(1)
    out = tick.output
    cset = out.control_set
    blocked = np.arange(cset.eroded_potential.shape[0]) < 100
    held = replace(
        tick,
        output=replace(
            out,
            control_set=replace(
                cset, eroded_potential=np.where(blocked, -np.inf, cset.eroded_potential)
            ),
            decision=replace(
                out.decision, h_profile=np.where(blocked, -np.inf, out.decision.h_profile)
            ),
        ),
    )
    surface = decision_surface(held, Params())
    assert surface.neg_inf_by(CAUSE_EDGE_MEMORY) == 100
    assert surface.edge_cols[:100].all() and not surface.edge_cols[100:].any()


@pytest.mark.parametrize(
    ("band", "height", "rows"),
    [
        (slice(228, 252), 480, slice(211, 269)),
        (slice(0, 4), 100, slice(0, 20)),
        (slice(95, 100), 100, slice(79, 100)),
    ],
)
def test_crop_rows_keep_the_band_and_a_margin_inside_the_image(
    band: slice, height: int, rows: slice
) -> None:
    assert crop_rows(band, height) == rows


def _status(playing: bool, run_id: int = 1, held: bool = False) -> SimpleNamespace:
    return SimpleNamespace(status=SimpleNamespace(playing=playing, held=held, run_id=run_id))


def test_the_detail_gate_keeps_its_rate_while_playing_and_lets_every_change_through() -> None:
    hz = [10.0]
    gate = DetailGate(lambda: hz[0])
    playing = _status(True)
    # (time [s], drawn?): the first frame of a run; then one period after the last due time,
    # on schedule when a frame comes a little late (0.21 → next due 0.3, not 0.31) ...
    for now, drawn in [
        (0.00, True),
        (0.03, False),
        (0.09, False),
        (0.10, True),
        (0.21, True),
        (0.29, False),
        (0.31, True),
        # ... and a period from now after a stall (not a burst of catching up).
        (1.50, True),
        (1.55, False),
        (1.60, True),
    ]:
        assert gate(playing, now_s=now) is drawn, now
    # Paused or held, every frame is a user's change: all are drawn.
    assert all(gate(_status(False), now_s=1.61 + i * 1e-3) for i in range(3))
    assert all(gate(_status(True, held=True), now_s=1.62 + i * 1e-3) for i in range(3))
    # Playing again: the next is due a period after the last change.
    assert not gate(playing, now_s=1.65)
    assert gate(playing, now_s=1.73)
    # A new run draws its first frame at once.
    assert gate(_status(True, run_id=2), now_s=1.74)
    # At 0 Hz nothing more in the run, until the rate is raised.
    hz[0] = 0.0
    assert not gate(_status(True, run_id=2), now_s=2.0)
    assert not gate(_status(True, run_id=2), now_s=9.0)
    assert gate(_status(True, run_id=3), now_s=9.1)
    assert not gate(_status(True, run_id=3), now_s=9.2)
    hz[0] = 5.0
    assert gate(_status(True, run_id=3), now_s=9.3)
    assert not gate(_status(True, run_id=3), now_s=9.4)


def test_the_display_rate_paces_a_playing_sim_and_never_a_change(studio: Studio) -> None:
    display = studio.display
    fastest = 1.0 / DISPLAY_MAX_HZ
    studio.display_hz = 4.0
    assert display.pace_s(_status(True)) == pytest.approx(0.25)  # type: ignore[arg-type]
    # Paused or held, the next frame is the answer to the user's next change.
    assert display.pace_s(_status(False)) == pytest.approx(fastest)  # type: ignore[arg-type]
    assert display.pace_s(_status(True, held=True)) == pytest.approx(fastest)  # type: ignore[arg-type]
    # The control's range bounds the rate.
    studio.display_hz = 1000.0
    assert studio.display_hz == DISPLAY_MAX_HZ
    assert display.pace_s(_status(True)) == pytest.approx(fastest)  # type: ignore[arg-type]
    studio.display_hz = 0.0
    assert studio.display_hz == DISPLAY_MIN_HZ
    assert display.pace_s(_status(True)) == pytest.approx(1.0 / DISPLAY_MIN_HZ)  # type: ignore[arg-type]


class _Atomic:
    """The one thing `DisplayLoop` asks of a viser server: `atomic()`."""

    @contextlib.contextmanager
    def atomic(self) -> Iterator[None]:
        yield


def test_a_pause_is_drawn_at_once_while_a_playing_frame_waits_its_turn() -> None:
    source: LatestSlot[Any] = LatestSlot()
    drawn: list[Any] = []
    display = DisplayLoop(
        _Atomic(),  # type: ignore[arg-type]
        source,
        ParamsSlot(Params()),
        preparers=(drawn.append,),
        params_watchers=(),
        playing_hz=lambda: 0.05,  # one playing frame every 20 s
    )
    display.start()
    try:
        source.put(_status(True))
        wait_until(lambda: len(drawn) == 1)
        source.put(_status(True))
        time.sleep(0.5)
        assert len(drawn) == 1  # the next playing frame is due 20 s after the first
        paused = _status(False)
        source.put(paused)
        wait_until(lambda: len(drawn) == 2, timeout_s=5.0)
        assert drawn[-1] is paused  # the waiting playing frame was replaced, never drawn
    finally:
        display.stop()
    assert not display.alive


def test_a_playing_sim_is_drawn_at_most_at_the_display_rate(studio: Studio) -> None:
    studio.display_hz = 2.0
    studio.start()
    studio.post(Play(True))
    wait_until(lambda: studio.display.frames >= 2)
    start_frames, start = studio.display.frames, time.monotonic()
    ticks_before = studio.sim.status.tick_id
    time.sleep(3.0)
    drawn, elapsed = studio.display.frames - start_frames, time.monotonic() - start
    # A cap: one frame per 0.5 s at most, whatever the machine (the sim ticked ~30 times as many).
    assert drawn <= 2.0 * elapsed + 1, (drawn, elapsed)
    assert drawn >= 1
    assert studio.sim.status.tick_id - ticks_before > 3 * drawn
    assert studio.display.errors == ()


def _label_tick(label: str) -> int:
    found = re.search(r"tick (\d+)", label)
    assert found is not None, label
    return int(found.group(1))


def test_detail_tabs_follow_at_their_rate_and_catch_up_on_pause(studio: Studio) -> None:
    studio.detail_hz = 0.0
    studio.start()
    studio.post(Play(True))
    views, overview = studio.views_panel, studio.overview_panel
    wait_until(lambda: studio.display.frames >= 3 and studio.sim.status.tick_id >= 3)
    first = _label_tick(views.images["τ"].label)
    wait_until(lambda: studio.sim.status.tick_id >= first + 20)
    wait_until(lambda: _label_tick(overview.command_text) >= first + 20)
    # At 0 Hz the detail tabs kept the run's first frame while the overview went on.
    assert _label_tick(views.images["τ"].label) == first
    assert _label_tick(studio.profiles_panel.note) == first
    studio.post(Play(False))
    wait_until(lambda: not studio.sim.status.playing)
    # Paused: every tab shows the overview's tick.
    wait_until(
        lambda: (
            _label_tick(views.images["τ"].label)
            == _label_tick(studio.profiles_panel.note)
            == _label_tick(overview.command_text)
            == studio.sim.status.tick_id
        )
    )
    # Playing at 10 Hz, the detail tabs move on (the display draws up to 30 frames a second).
    studio.detail_hz = 10.0
    paused_at = studio.sim.status.tick_id
    studio.post(Play(True))
    wait_until(lambda: _label_tick(views.images["τ"].label) > paused_at)
    assert studio.display.errors == ()


def test_the_overview_crops_are_the_views_rows(studio: Studio) -> None:
    studio.start()
    for _ in range(120):  # head_on tick 120: the car ahead, widened by its margins
        studio.post(Step())
    wait_until(lambda: studio.sim.status.tick_id == 120, timeout_s=20.0)
    overview, views = studio.overview_panel, studio.views_panel
    wait_until(
        lambda: (
            views.images["F*"].label.endswith(" tick 120")
            and "**tick 120**" in overview.command_text
        )
    )
    view = studio.latest()
    assert view is not None and view.tick is not None
    rows = crop_rows(view.tick.output.band, view.params.camera.height_px)
    assert f"rows {rows.start}–{rows.stop - 1}/" in overview.images["camera"].label
    for name in ("camera", "τ"):
        assert np.array_equal(overview.images[name].image, views.images[name].image[rows])
    # F* is coloured over the crop's own range, but −∞, the strips and the lines fall on the
    # same pixels.
    surface = overview.last_surface
    assert surface is not None and surface.margin_cols.any()
    crop, whole = overview.images["F*"].image, views.images["F*"].image[rows]
    dim_margins = tuple(int(0.4 * c) for c in LAYER_RGB["margins"])
    for rgb in (
        render.NEG_INF_RGB,
        LAYER_RGB["margins"],
        dim_margins,
        render.BAND_RGB,
        render.CHOSEN_RGB,
    ):
        assert np.array_equal(np.all(crop == rgb, axis=2), np.all(whole == rgb, axis=2)), rgb
    strip = np.all(crop == dim_margins, axis=2) | np.all(crop == LAYER_RGB["margins"], axis=2)
    assert strip[:, surface.margin_cols].any() and not strip[:, ~surface.margin_cols].any()


def test_hold_redecides_the_held_tick_on_every_change(studio: Studio) -> None:
    studio.start()
    for _ in range(75):
        studio.post(Step())
    wait_until(lambda: studio.sim.status.tick_id == 75, timeout_s=20.0)
    studio.post(Hold(True))
    wait_until(lambda: studio.sim.status.held)
    held = studio.latest()
    assert held is not None and held.tick is not None
    studio.params.update(lambda p: p.replace("hard.alpha", 400.0))
    wait_until(lambda: studio.latest().params.hard.alpha == 400.0)
    view = studio.latest()
    assert view.status.tick_id == 75 and view.status.held
    assert view.tick.frame is held.tick.frame
    assert not np.array_equal(view.tick.output.hard_potential, held.tick.output.hard_potential)
    assert studio.sim.session.metrics.frames == 75
    studio.post(Step())  # moving on lets go
    wait_until(lambda: studio.sim.status.tick_id == 76 and not studio.sim.status.held)


def test_a_late_press_asks_for_what_its_button_said_not_the_opposite(studio: Studio) -> None:
    """Play and Pause (Hold frame and Let go) are two buttons, one shown at a time.

    A press that arrives after the state changed (a run ended as the user pressed Pause) asks
    for the state the sim is already in, and changes nothing: with one button that flipped a
    flag, that press restarted the run."""
    controls = studio.sim_panel.controls
    studio.start()
    wait_until(lambda: controls["play"].visible and not controls["pause"].visible)
    controls["play"].value = True  # a press runs its callback, as a browser's does
    wait_until(lambda: studio.sim.status.playing)
    wait_until(lambda: controls["pause"].visible and not controls["play"].visible)
    controls["pause"].value = True
    wait_until(lambda: not studio.sim.status.playing)
    wait_until(lambda: controls["play"].visible and not controls["pause"].visible)
    run, tick = studio.sim.status.run_id, studio.sim.status.tick_id

    controls["pause"].value = True  # late: the page still showed Pause
    controls["let_go"].value = True  # late: nothing is held
    studio.post(Step())  # after both, in the sim's queue: when it shows, both were applied
    wait_until(lambda: studio.sim.status.tick_id == tick + 1)
    status = studio.sim.status
    assert (status.playing, status.held, status.run_id) == (False, False, run)

    controls["hold"].value = True
    wait_until(lambda: studio.sim.status.held)
    wait_until(lambda: controls["let_go"].visible and not controls["hold"].visible)
    controls["let_go"].value = True
    wait_until(lambda: not studio.sim.status.held)
    wait_until(lambda: controls["hold"].visible and not controls["let_go"].visible)
    assert (studio.sim.status.tick_id, studio.sim.status.run_id) == (tick + 1, run)


def test_the_3d_view_says_which_moment_it_shows_when_it_does_not_follow_the_run(
    studio: Studio,
) -> None:
    world = studio.world_panel
    world.max_hz = 0.0  # drawn when a run starts and when paused
    note = world._gui_note
    studio.start()
    studio.post(Play(True))
    wait_until(lambda: _ticks(studio) > 30)
    # Playing, it still shows the run's start, and says so.
    wait_until(lambda: "t = 0.0 s" in note.content and "3D view [Hz]" in note.content)
    studio.post(Play(False))
    wait_until(lambda: note.content == "")  # paused: it shows the current moment
    world.max_hz = 2.0
    studio.post(Play(True))
    wait_until(lambda: _ticks(studio) > 60)
    assert note.content == ""  # following the run
    world.max_hz = 0.0
    wait_until(lambda: re.search(r"t = \d+\.\d s", note.content) is not None)
    assert "t = 0.0 s" not in note.content  # the moment it last drew, not the run's start


def test_a_loaded_preset_is_the_one_shown(studio: Studio) -> None:
    studio.start()
    studio.post(SetPreset("sharp"))
    wait_until(lambda: studio.sim.status.preset == "sharp")
    studio.post(Step())
    wait_until(lambda: studio.sim.status.tick_id == 1)
    assert studio.sim.session.metrics.to_dict()["preset"] == "sharp"
    wait_until(lambda: "preset `sharp`" in studio.overview_panel.command_text)
