"""Sim controls: scenario, seed, agents, play/pause, step, reset, speed; and the sim's status.

Every control only posts a command to the sim thread (`CommandQueue`); nothing here touches the
Session. The status line, and which of Play and Pause (Hold frame and Let go) is shown, are
drawn from the `SimStatus` the sim thread publishes, so they show what the sim does, not what
was last clicked; each of those buttons asks for its own state (`toggle.ToggleButtons`).
"""

from __future__ import annotations

from collections.abc import Callable

import viser

from .. import sim2d
from .commands import (
    SPEED_MAX,
    SPEED_MIN,
    CommandQueue,
    Hold,
    Play,
    Published,
    Reset,
    SetSpeed,
    Step,
    Switch,
)
from .toggle import Face, ToggleButtons

#: Scenarios that take an agent count, with their default count (the scenario registry's).
AGENT_DEFAULTS = sim2d.AGENT_DEFAULTS

_PLAY_LABEL = "Play"
_PAUSE_LABEL = "Pause"
_HOLD_LABEL = "Hold frame"
_RELEASE_LABEL = "Let go"

#: Keyboard shortcuts for the whole page: Space = Play/Pause, "." = Step, "r" = Reset. viser
#: has no keyboard API, so a tiny HTML element installs one document listener (once per page)
#: that clicks the button of that name; keys typed into a field or on a slider are left alone.
KEYS_HTML = (
    '<img src="data:," alt="" style="display:none" onerror="'
    "if(!window.__ispKeys){window.__ispKeys=1;document.addEventListener('keydown',function(e){"
    "var t=e.target;if(e.ctrlKey||e.metaKey||e.altKey)return;"
    "if(t&&(t.tagName==='INPUT'||t.tagName==='TEXTAREA'||t.isContentEditable||"
    "(t.getAttribute&&t.getAttribute('role')==='slider')))return;"
    "var k=e.key,names=k===' '?['Pause','Play']:k==='.'?['Step']:(k==='r'||k==='R')?['Reset']"
    ":null;if(!names)return;var bs=document.querySelectorAll('button');"
    "for(var i=0;i<bs.length;i++){if(names.indexOf(bs[i].textContent.trim())>=0){"
    "e.preventDefault();bs[i].click();return;}}},true);}"
    '">'
    "<small>keys: <b>Space</b> play/pause · <b>.</b> step · <b>r</b> reset</small>"
)


def default_agents(scenario: str) -> int:
    """The agent count a scenario starts with (0 for scenarios without agents to choose)."""
    return AGENT_DEFAULTS.get(scenario, 0)


class SimPanel:
    """Scenario, seed and agent count, play/pause, single step, reset and speed.

    Args:
        gui: where to add the controls.
        commands: the sim thread's command queue.
        scenario, seed, agents: what the sim starts with.
        playing: whether it starts running.
        speed: the starting multiple of real time.
        notify: called with (title, body) when the sim reports a new error (the composition
            root shows it to every client).
    """

    def __init__(
        self,
        gui: viser.GuiApi,
        commands: CommandQueue,
        *,
        scenario: str,
        seed: int,
        agents: int | None,
        playing: bool,
        speed: float = 1.0,
        notify: Callable[[str, str], None] | None = None,
    ) -> None:
        self._commands = commands
        self._notify = notify
        self._notified_error: str | None = None
        self._shown_status: tuple[object, ...] | None = None

        self._gui_scenario = gui.add_dropdown(
            "scenario",
            sim2d.SCENARIOS,
            initial_value=scenario,
            hint="the world to drive in; switching starts it from the beginning",
        )
        self._gui_seed = gui.add_number(
            "seed", int(seed), min=0, step=1, hint="seed of the world's random generator"
        )
        start_agents = default_agents(scenario) if agents is None else int(agents)
        self._gui_agents = gui.add_number(
            "agents",
            start_agents,
            min=0,
            max=sim2d.MAX_AGENTS,
            step=1,
            disabled=scenario not in AGENT_DEFAULTS,
            hint="agent count (crowd, crossing); other scenarios have a fixed cast",
        )
        self._play = ToggleButtons(
            gui,
            off=Face(_PLAY_LABEL, viser.Icon.PLAYER_PLAY),
            on=Face(_PAUSE_LABEL, viser.Icon.PLAYER_PAUSE),
            state=playing,
            request=lambda wanted: self._commands.post(Play(wanted)),
        )
        self._gui_step = gui.add_button("Step", hint="one tick (while paused)", color="gray")
        self._hold = ToggleButtons(
            gui,
            off=Face(
                _HOLD_LABEL,
                viser.Icon.HAND_STOP,
                "gray",
                "keep this frame: every parameter change re-runs the pipeline on it (the tick "
                "does not change); Play, Step or Reset let go",
            ),
            on=Face(
                _RELEASE_LABEL,
                viser.Icon.HAND_STOP,
                "orange",
                "stop re-running the pipeline on this frame (the sim stays paused)",
            ),
            state=False,
            request=lambda wanted: self._commands.post(Hold(wanted)),
        )
        self._gui_reset = gui.add_button(
            "Reset", hint="start the scenario again with the current parameters", color="gray"
        )
        self._gui_speed = gui.add_slider(
            "speed ×",
            min=SPEED_MIN,
            max=SPEED_MAX,
            step=0.25,
            initial_value=float(speed),
            hint="simulated seconds per wall-clock second",
        )
        self._gui_status = gui.add_markdown("starting…")
        self._gui_keys = gui.add_html(KEYS_HTML)

        self._gui_scenario.on_update(lambda _: self._on_scenario())
        self._gui_seed.on_update(lambda _: self._post_switch())
        self._gui_agents.on_update(lambda _: self._post_switch())
        self._gui_step.on_click(lambda _: self._commands.post(Step()))
        self._gui_reset.on_click(lambda _: self._commands.post(Reset()))
        self._gui_speed.on_update(
            lambda _: self._commands.post(SetSpeed(float(self._gui_speed.value)))
        )

    @property
    def controls(self) -> dict[str, object]:
        """The handles by name, for tests: scenario, seed, agents, play and pause (one shown at
        a time), step, hold and let_go (likewise), reset, speed."""
        return {
            "scenario": self._gui_scenario,
            "seed": self._gui_seed,
            "agents": self._gui_agents,
            "play": self._play.off,
            "pause": self._play.on,
            "step": self._gui_step,
            "hold": self._hold.off,
            "let_go": self._hold.on,
            "reset": self._gui_reset,
            "speed": self._gui_speed,
        }

    @property
    def status_text(self) -> str:
        """The status markdown as last drawn."""
        return self._gui_status.content

    # -- callbacks (viser's thread pool): post only ------------------------------------------

    def _on_scenario(self) -> None:
        scenario = self._gui_scenario.value
        takes_agents = scenario in AGENT_DEFAULTS
        self._gui_agents.disabled = not takes_agents
        if takes_agents and self._gui_agents.value != default_agents(scenario):
            # Runs _post_switch through the agents callback, which posts the switch.
            self._gui_agents.value = default_agents(scenario)
            return
        self._post_switch()

    def _post_switch(self) -> None:
        scenario = self._gui_scenario.value
        agents = int(self._gui_agents.value) if scenario in AGENT_DEFAULTS else None
        seed = max(0, int(self._gui_seed.value))
        self._commands.post(Switch(scenario, seed, agents))

    # -- display thread ---------------------------------------------------------------------

    def draw(self, view: Published) -> None:
        """Show the sim's state (only when it changed: every update is a message)."""
        status = view.status
        if status.error and status.error != self._notified_error and self._notify is not None:
            self._notify("Simulation error", status.error)
        self._notified_error = status.error
        t_s = view.snapshot.t_s
        rt = status.realtime_factor
        key = (
            status.playing,
            status.held,
            status.preset,
            status.done,
            status.error,
            status.speed,
            status.scenario,
            status.seed,
            status.agents,
            round(t_s, 1),
            None if rt != rt else round(rt, 2),
        )
        if key == self._shown_status:
            return
        self._shown_status = key
        self._play.show(status.playing)
        self._hold.show(status.held)
        state = "running" if status.playing else ("done" if status.done else "paused")
        if status.held:
            state = "held"
        agents = f", {status.agents} agents" if status.agents is not None else ""
        rt_text = "–" if rt != rt else f"{rt:.2f}×"
        lines = [
            f"**{state}** · `{status.scenario}` seed {status.seed}{agents} · t = {t_s:.1f} s",
            f"speed {status.speed:g}× asked, {rt_text} achieved · preset `{status.preset}`",
        ]
        if status.held:
            lines.append("frame held: every parameter change re-decides this tick")
        if status.done:
            lines.append("goal reached or time up — **Play** starts the run again")
        if status.error:
            lines.append(
                f"**⚠ error:** `{status.error}` — the sim paused; change parameters and **Reset**"
            )
        self._gui_status.content = "  \n".join(lines)
