"""The overview: cause and effect of one tick on one screen, the studio's default view.

One tab holds the tick line and the command, the camera (band, chosen and desired columns), τ,
the hard field F and the decision surface F* as images cropped to the rows that carry
information (the band and a margin, `crop_rows`; each label says which rows), and the chart of
the decision profile stage by stage (`surface.py`). Each drawn frame is one tick: every image
label, the chart title and the command line name the same tick. Every view's own tab keeps the
full-size detail.

The F* image is what the controller decides on: above and below the band, w·F + F_B^d + F_B^u
(the weighted field plus the biases); in the band rows, H itself (after the hazard margins, the
erosion and the edge memory). Each rule that lowered a column is a layer the user can toggle:
a coloured strip over the columns it lowered (`LAYER_RGB`) and its stage in the chart.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import viser

from .. import render
from ..isp.params import Params
from ..surface import (
    CAUSE_EDGE_MEMORY,
    CAUSE_EROSION,
    CAUSE_FIELD,
    CAUSE_MARGINS,
    LAYERS,
    Surface,
    crop_rows,
)
from .commands import Published
from .plots_panel import (
    CHOSEN_SERIES,
    DESIRED_SERIES,
    _spike,
    add_profile_plot,
    clip_neg_inf,
    plot_floor,
)
from .views_panel import (
    LEGENDS,
    SurfaceOfTick,
    _assign,
    _range_text,
    camera_image,
    surface_view,
)

Apply = Callable[[], None]

JPEG_QUALITY = 80
#: The overview's F is coloured on symlog(F) from this value (F = −10⁴) up to the largest
#: finite value: a fixed scale, so that colours compare across frames and parameters.
HARD_SYMLOG_MIN = -4.0


class OverviewPanel:
    """The "Overview" tab: tick, command, four cropped images and the decision chart.

    Args:
        gui: the GUI API that owns `panel`.
        panel: the tabbed views panel; the overview must be its first tab (the default).
        width_px, height_px: the camera size (for placeholders).
        redraw: asks the display to draw the newest tick again (a paused sim publishes
            nothing new, and a toggled layer must still show at once).
        changed: how many parameters of a snapshot differ from the loaded preset (shown
            beside its name).
        surfaces: the decision surface of a tick (`SurfaceOfTick`, shared with the views).
    """

    _SERIES = (
        {"label": "column"},
        {"label": "band F", "stroke": "#4dabf7", "width": 1.0},
        {"label": "× yaw", "stroke": "#15aabf", "width": 1.0},
        {"label": "+ margins", "stroke": "#ff922b", "width": 1.5},
        {"label": "eroded", "stroke": "#fab005", "width": 1.5},
        {"label": "+ edge memory", "stroke": "#868e96", "width": 1.5},
        {"label": "H", "stroke": "#e8590c", "width": 2.5},
        {"label": "a_max", "stroke": "#adb5bd", "width": 1.0, "scale": "accel"},
        {"label": "course cap", "stroke": "#e03131", "width": 1.5, "scale": "accel"},
        CHOSEN_SERIES,
        DESIRED_SERIES,
    )

    def __init__(
        self,
        gui: viser.GuiApi,
        panel: viser.PanelHandle,
        *,
        width_px: int = 640,
        height_px: int = 480,
        redraw: Callable[[], None] | None = None,
        changed: Callable[[Params], int] | None = None,
        surfaces: Callable[[Any, Params], Surface] | None = None,
    ) -> None:
        self._gui = gui
        self._redraw = redraw
        self._changed = changed
        self._surfaces = surfaces if surfaces is not None else SurfaceOfTick()
        self._labels = render.LabelColours()
        self._drawn_tick: object = None
        self._drawn_key: tuple[Any, ...] | None = None
        self._layers = frozenset(key for key, _, _ in LAYERS)
        self.last_surface: Surface | None = None
        rows = crop_rows(slice(height_px // 2 - 12, height_px // 2 + 12), height_px)
        blank = render.blank(rows.stop - rows.start, width_px)

        def image(label: str) -> viser.GuiImageHandle:
            return gui.add_image(blank, label=label, format="jpeg", jpeg_quality=JPEG_QUALITY)

        with panel.add_tab("Overview", viser.Icon.LAYOUT_DASHBOARD):
            self._gui_command = gui.add_markdown("**tick –** · no tick yet: press Play or Step")
            self._gui_camera = image("camera")
            self._gui_tau = image("τ")
            self._gui_hard = image("F")
            self._gui_surface = image("F*")
            self._gui_plot_note = gui.add_markdown("decision profile")
            self._gui_plot = add_profile_plot(
                gui,
                self._SERIES,
                title="decision profile (symlog)",
                width_px=width_px,
                accel_label="accel",
                aspect=3.0,
                # symlog values on a linear axis: uPlot's arcsinh axis drew every series over
                # x = 0..1 in a chart this flat.
                y_label="symlog potential",
                y_scale={"auto": True},
            )
            self._gui_help = gui.add_button_group("colours ?", tuple(LEGENDS))
            self._gui_layers = {
                key: gui.add_checkbox(label, True, hint=f"show the {label} layer of F*")
                for key, label, _ in LAYERS
            }
        self._gui_help.on_click(self._on_help)
        for checkbox in self._gui_layers.values():
            checkbox.on_update(lambda _: self._on_layers())

    @property
    def layers(self) -> frozenset[str]:
        """The layers of F* shown (the checkboxes)."""
        return self._layers

    # -- callbacks (viser's pool): handle assignments only -----------------------------------

    def _on_help(self, event: viser.GuiEvent) -> None:
        view = self._gui_help.value
        if event.client is not None:
            event.client.add_notification(
                f"{view}: what the colours mean",
                LEGENDS.get(view, ""),
                color="blue",
                auto_close_seconds=15.0,
            )

    def _on_layers(self) -> None:
        # The next frame redraws with the new layers (read once per frame).
        self._layers = frozenset(key for key, box in self._gui_layers.items() if box.value)
        self._drawn_tick = None
        if self._redraw is not None:
            self._redraw()

    # -- the display thread -----------------------------------------------------------------

    @property
    def images(self) -> dict[str, viser.GuiImageHandle]:
        """The image handles by view name, for tests."""
        return {
            "camera": self._gui_camera,
            "τ": self._gui_tau,
            "F": self._gui_hard,
            "F*": self._gui_surface,
        }

    @property
    def command_text(self) -> str:
        """The tick and command markdown as last drawn."""
        return self._gui_command.content

    @property
    def layer_controls(self) -> dict[str, viser.GuiCheckboxHandle]:
        """The layer checkboxes by key (`LAYERS`), for tests."""
        return dict(self._gui_layers)

    @property
    def plot(self) -> viser.GuiUplotHandle:
        """The chart handle, for tests."""
        return self._gui_plot

    def prepare(self, view: Published) -> Apply | None:
        """Colour the cropped views and the chart of `view.tick`; return what assigns them."""
        tick = view.tick
        status = view.status
        state = "HELD" if status.held else ("running" if status.playing else "paused")
        if tick is None:
            text = f"**tick –** · {state} · no tick yet: press Play or Step"
            return lambda: setattr(self._gui_command, "content", text)
        layers = self._layers
        key = (layers, state, status.tick_id, status.preset)
        if tick is self._drawn_tick and key == self._drawn_key:
            return None
        params = view.params
        out = tick.output
        command = tick.command
        labels = tick.frame.labels
        height, width = labels.shape
        band = out.band
        rows = crop_rows(band, height)
        crop = labels[rows]
        tick_id = status.tick_id
        where = f"tick {tick_id} · rows {rows.start}–{rows.stop - 1}/{height}"
        updates: list[tuple[Any, str, Any]] = []
        self._drawn_tick, self._drawn_key = tick, key
        surface = self._surfaces(tick, params)
        self.last_surface = surface

        # Only the cropped rows are coloured (an eighth of the camera's at 640×480), with the
        # views' own functions: the lines and dashes fall where they do in the full images.
        updates.append((self._gui_camera, "image", camera_image(self._labels, tick, rows)))
        updates.append((self._gui_camera, "label", f"camera · band · chosen · desired · {where}"))
        updates.append((self._gui_tau, "image", render.gather(render.tau_colors(out.tau_s), crop)))
        updates.append((self._gui_tau, "label", f"τ [s] · {where}"))
        # A fixed scale (not the frame's own range): the same potential has the same colour
        # in every frame and under every parameter, so a held frame shows what α changed.
        hard_symlog = render.symlog(out.hard_potential)
        top = render.finite_range(hard_symlog)
        hard_range = (HARD_SYMLOG_MIN, max(0.0, top[1] if top is not None else 0.0))
        hard_colors, _ = render.table_colors(
            hard_symlog, render.POTENTIAL_LUT, value_range=hard_range
        )
        updates.append((self._gui_hard, "image", render.gather(hard_colors, crop)))
        updates.append(
            (
                self._gui_hard,
                "label",
                f"F = C_h(τ) · symlog [{hard_range[0]:g}, {hard_range[1]:.3g}] · magenta = −∞ "
                f"· {where}",
            )
        )
        surface_rgb, surface_range = surface_view(tick, surface, rows, layers)
        updates.append((self._gui_surface, "image", surface_rgb))
        scale = _range_text(surface_range, "symlog")
        updates.append(
            (
                self._gui_surface,
                "label",
                f"F* · {scale} · magenta = −∞ · {_causes(surface, layers)} · {where}",
            )
        )

        floor = plot_floor(surface.raw, surface.yaw, surface.margins, surface.eroded, surface.h)
        # No NaN for uPlot: without a binding cap the line sits at the top of the accel range.
        accel_max = params.control.accel_shape.range_max
        cap = surface.course_cap if surface.course_cap is not None else accel_max
        # A hidden layer's stage repeats the stage before it (as if the rule changed nothing):
        # the series and their number stay the same, so the chart is never rebuilt (replacing
        # uPlot's series while data streamed in left it drawing every series over x = 0..1).
        stages = [surface.raw]
        for key, stage in (
            ("yaw", surface.yaw),
            ("margins", surface.margins),
            ("erosion", surface.eroded),
            ("edge", surface.edge),
            ("biases", surface.h),
        ):
            stages.append(stage if key in layers else stages[-1])
        if "course" not in layers:
            cap = accel_max
        x = np.arange(width, dtype=np.float64)
        updates.append(
            (
                self._gui_plot,
                "data",
                (
                    x,
                    *(_symlog(clip_neg_inf(stage, floor)) for stage in stages),
                    np.asarray(out.control_set.a_max, dtype=np.float64),
                    np.full(width, cap),
                    _spike(width, command.column, -1.1, 1.1),
                    _spike(width, command.desired_column, -1.1, 1.0),
                ),
            )
        )
        blocked = " · BLOCKED" if command.blocked else ""
        # In a markdown line, not the chart's title: a title changing every frame rebuilt the
        # uPlot chart, which under load was left drawing every series over x = 0..1.
        updates.append(
            (
                self._gui_plot_note,
                "content",
                f"decision profile · tick {tick_id} · −∞ drawn at {floor:.4g}{blocked}",
            )
        )

        changed = self._changed(params) if self._changed is not None else None
        updates.append((self._gui_command, "content", _command_text(view, surface, state, changed)))
        return _assign(updates)


def _symlog(values: np.ndarray) -> np.ndarray:
    return render.symlog(values).astype(np.float64)


def _causes(surface: Surface, layers: frozenset[str]) -> str:
    """Which rule made how many columns −∞, and how many columns the margins lowered."""
    parts = [f"−∞ by F {surface.neg_inf_by(CAUSE_FIELD)}"]
    for key, cause, name in (
        ("margins", CAUSE_MARGINS, "margins"),
        ("erosion", CAUSE_EROSION, "erosion"),
        ("edge", CAUSE_EDGE_MEMORY, "edge"),
    ):
        if key in layers:
            parts.append(f"{name} {surface.neg_inf_by(cause)}")
    text = ", ".join(parts)
    if "margins" in layers:
        text += f" · margins lower {int(np.count_nonzero(surface.margin_cols))}"
    return text


def _command_text(view: Published, surface: Surface, state: str, changed: int | None) -> str:
    tick = view.tick
    assert tick is not None
    command = tick.command
    steer = np.degrees(command.steer_rad)
    blocked = " · **BLOCKED: full brake**" if command.blocked else ""
    cap = ""
    if surface.course_cap is not None:
        cap = f" (course cap: {surface.allowed_accel:+.2f} → {surface.course_cap:+.2f})"
    return (
        f"**tick {view.status.tick_id}** · t = {view.snapshot.t_s:.2f} s · **{state}** · "
        f"preset `{view.status.preset}`"
        f"{'' if changed is None else f' · {changed} changed'}  \n"
        f"**command** steer {steer:+.1f}° · accel {command.accel:+.2f}{cap}{blocked} · "
        f"column {command.column} (desired {command.desired_column})"
    )
