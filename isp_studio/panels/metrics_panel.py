"""The chosen command and the run's live metrics, as markdown."""

from __future__ import annotations

import math
import time

import viser

from .commands import Published

#: Text is redrawn at most this often: a markdown update re-renders the element in the
#: browser, and ten times a second is as fast as anyone reads numbers.
TEXT_MAX_HZ = 10.0


def _fmt(value: float, unit: str = "", digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "∞" if value == math.inf else "–"
    return f"{value:.{digits}g}{unit}"


class MetricsPanel:
    """Command (steer, accel, blocked, braking adequate) and metrics of the running tick."""

    def __init__(self, gui: viser.GuiApi) -> None:
        self._gui_command = gui.add_markdown("**command** –")
        self._gui_metrics = gui.add_markdown("")
        self._last_draw_s = 0.0
        self._draw_times: list[float] = []

    @property
    def command_text(self) -> str:
        """The command markdown as last drawn."""
        return self._gui_command.content

    @property
    def metrics_text(self) -> str:
        """The metrics markdown as last drawn."""
        return self._gui_metrics.content

    def draw(self, view: Published) -> None:
        """Show the command and the metrics of `view.tick` (throttled to TEXT_MAX_HZ)."""
        now = time.monotonic()
        self._draw_times = [t for t in self._draw_times if now - t < 1.0] + [now]
        # Throttle only while running: a paused sim publishes rarely, and its last state must
        # be shown (nothing would come later to redraw it).
        if view.status.playing and now - self._last_draw_s < 1.0 / TEXT_MAX_HZ:
            return
        self._last_draw_s = now
        tick = view.tick
        snap = view.snapshot
        if tick is None:
            self._gui_command.content = "**command** – (no tick yet: press Play or Step)"
            return
        cmd = tick.command
        m = tick.metrics
        steer_deg = math.degrees(cmd.steer_rad)
        blocked = "**BLOCKED: full brake**" if cmd.blocked else "free"
        adequate = "yes" if cmd.braking_adequate else "**no** (τ̇ < −0.5)"
        self._gui_command.content = (
            f"**command** (tick {view.status.tick_id}) steer {steer_deg:+.1f}° · "
            f"accel {cmd.accel:+.2f} · {blocked}  \n"
            f"column {cmd.column} (desired {cmd.desired_column}) · braking adequate: {adequate}"
        )
        goal_x, goal_y, goal_r = snap.goal
        x, y, _ = snap.ego_pose
        to_goal = max(0.0, math.hypot(goal_x - x, goal_y - y) - goal_r)
        timings = tick.output.timings_ms
        self._gui_metrics.content = (
            f"| metric | value |\n|---|---|\n"
            f"| elapsed | {snap.t_s:.1f} s ({m.get('frames', 0)} ticks) |\n"
            f"| speed | {snap.speed_mps:.2f} m/s |\n"
            f"| distance to goal | {to_goal:.1f} m{' (reached)' if snap.reached_goal else ''} |\n"
            f"| collisions | {m.get('collisions', snap.collisions)} |\n"
            f"| min TTC (true) | {_fmt(m.get('min_ttc_s', math.nan), ' s')} |\n"
            f"| min clearance | {_fmt(m.get('min_clearance_m', math.nan), ' m')} |\n"
            f"| pipeline | {timings.get('total', math.nan):.1f} ms (median "
            f"{_fmt(m.get('pipeline_ms_median', math.nan), ' ms')}) |\n"
            f"| display | {len(self._draw_times)} frames/s |\n"
        )
