"""The image views of one tick: labels, τ, the hard field, the bias fields and F*.

Each view is a JPEG image (RGB uint8, quality `JPEG_QUALITY`): measured here, a 640×480 JPEG
costs about 1 ms to encode and reaches Chromium ~30 times a second, where PNG costs 7–13 ms and
reaches ~23 (docs/architecture.md). All colouring is in `render.py`; this panel only picks what to
draw and keeps the handles.

Colour keys (also shown under the images):

- labels: one colour per label id (the 3-D world uses the same palette) over a sky/ground
  backdrop where nothing was hit; the band's edges are white lines, the chosen column green,
  the desired column dashed cyan.
- τ: turbo on a fixed [0, 10] s scale, red = imminent; dark = +inf (nothing approaching),
  light grey = receding.
- F (hard field) and F*: viridis on symlog(potential) over the finite values only; magenta =
  -inf (a hard constraint), never an end of the colormap.
- rate: blue–white–red on symlog(rate), symmetric about 0; magenta where F is -inf.
- biases: viridis over the soft range [C_s.range_min, C_s.range_max], the same every frame.

While the sim plays, these tabs (and Profiles) redraw at most "Detail tabs [Hz]" times a second
(`DetailGate`); the overview, the default tab, shows every frame. viser does not tell the server
which tab a page shows, so without a limit every frame coloured, encoded and sent every tab's
full-size images: with the limit, a display frame of crowd on the 2-core box went from ~35 to
~13 ms (no page connected). The default is 2 Hz: on 2 cores the server's CPU is the browser's
CPU. At 10 Hz the overview reached the page 2–5 frames a second less than at 5 (crowd, the 3-D
view frozen), and at 5 it reached it 21.1, 23.2 and 26.1 times a second where 2 gave 23.4, 22.6
and 28.7 (alternating 12 s windows, the 3-D view at 1 Hz; a detail frame takes ~18 ms of the
display thread). The overview is the live view; the detail tabs are for looking closely, paused
or held, when every change redraws every tab at once. Each view's label names the tick it shows.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
import viser

from .. import render
from ..isp.params import Params
from ..surface import LAYER_RGB, Surface, crop_rows, decision_surface, surface_image
from .commands import Published

#: What `prepare` returns: assigns the prepared values to the handles (inside atomic()).
Apply = Callable[[], None]

JPEG_QUALITY = 80
#: The dotted rows on the camera view that mark the overview's crop.
CROP_RGB = (150, 150, 150)

#: What each view's colours mean (the help buttons show these; the tabs repeat them).
LEGENDS = {
    "camera": (
        "One colour per object label (the 3-D world uses the same palette) over sky and "
        "ground. White lines: the horizon band; green: the chosen column; dashed cyan: the "
        "desired column. The overview crops to the band and a margin (rows in the label)."
    ),
    "τ": (
        f"τ per object: turbo on [0, {render.TAU_DISPLAY_MAX_S:g}] s, red = imminent; "
        "dark = +∞ (nothing approaching); light grey = receding."
    ),
    "F": (
        "Viridis on symlog(F) = sign·log10(1+|F|), over the finite values only; "
        "magenta = −∞ (a hard constraint)."
    ),
    "F*": (
        "What the controller decides on. Rows outside the band: w·F + F_B^d + F_B^u (viridis "
        "on symlog, magenta = −∞). Band rows: H, the chosen-on profile. Strips show the "
        "columns each rule lowered: orange = hazard margins, yellow = erosion, grey = edge "
        "memory, red = objects on a collision course (their cap limits the accel)."
    ),
    "profiles": (
        "The decision profile stage by stage: band F, × yaw weights, + hazard margins, eroded, "
        "+ edge memory, H = + biases (left, arcsinh axis); a_max and the course cap on the "
        "right axis. Green spike: chosen column, blue: desired. −∞ is drawn at the floor "
        "given in the line above the chart."
    ),
}


#: The detail tabs redraw at most this often by default while the sim plays ("Detail tabs [Hz]").
DETAIL_MAX_HZ = 2.0
#: Upper end of the "Detail tabs [Hz]" control (the display draws at most 30 frames a second).
DETAIL_HZ_LIMIT = 30.0


def add_detail_rate(
    gui: viser.GuiApi, max_hz: float = DETAIL_MAX_HZ
) -> viser.GuiSliderHandle[float]:
    """The "Detail tabs [Hz]" control (in the caller's container context)."""
    return gui.add_slider(
        "Detail tabs [Hz]",
        min=0.0,
        max=DETAIL_HZ_LIMIT,
        step=1.0,
        initial_value=float(max_hz),
        hint="how often every view's own tab and Profiles redraw while the sim runs (0: once "
        "per run); the Overview shows every frame. Paused or held, every change redraws all. "
        "Each tab costs the server and the browser CPU even when another tab is shown.",
    )


class DetailGate:
    """Whether a detail panel draws the frame it is given.

    Always while the sim is paused or held (every change is the user's), and for the first
    frame of a run; while it plays, at most `rate()` times a second (0: no more in that run).
    The next frame is due one period after the last one was due (so the rate holds on
    average when frames come irregularly), or one period from now after a stall.
    """

    def __init__(self, rate: Callable[[], float]) -> None:
        self._rate = rate
        self._next_s = 0.0
        self._run: int | None = None

    def __call__(self, view: Published, now_s: float | None = None) -> bool:
        status = view.status
        now = time.monotonic() if now_s is None else now_s
        hz = self._rate()
        if status.playing and not status.held and status.run_id == self._run:
            if hz <= 0.0 or now < self._next_s:
                return False
            period = 1.0 / hz
            on_schedule = now - self._next_s < period
            self._next_s = self._next_s + period if on_schedule else now + period
            return True
        self._run = status.run_id
        # At 0 Hz nothing is due until the rate is raised, and then at once.
        self._next_s = now + 1.0 / hz if hz > 0.0 else now
        return True


class SurfaceOfTick:
    """The decision surface of the newest tick, computed once for every panel that shows it
    (the display thread's; ~5 ms a frame at 640 columns)."""

    def __init__(self) -> None:
        self._key: tuple[object, object] | None = None
        self._surface: Surface | None = None

    def __call__(self, tick: Any, params: Params) -> Surface:
        key = self._key
        if self._surface is None or key is None or key[0] is not tick or key[1] is not params:
            self._surface = decision_surface(tick, params)
            self._key = (tick, params)
        return self._surface


def camera_image(colours: render.LabelColours, tick: Any, shown: slice) -> np.ndarray:
    """The camera view of `tick` over the camera rows `shown`: one colour per label, the
    band's edges, the chosen and desired columns, and the overview's crop as dotted rows."""
    labels = tick.frame.labels
    out = tick.output
    image = colours.image(labels, out.tau_s.shape[0], shown)
    dots = (np.arange(labels.shape[1]) // 3) % 2 == 0
    crop = crop_rows(out.band, labels.shape[0])
    for row in (crop.start, crop.stop - 1):
        if shown.start <= row < shown.stop:
            image[row - shown.start, dots] = CROP_RGB
    _draw_lines(image, tick, shown.start)
    return image


def surface_view(
    tick: Any, surface: Surface, shown: slice, layers: frozenset[str]
) -> tuple[np.ndarray, tuple[float, float] | None]:
    """F* of `tick` over the camera rows `shown` with the band's edges and the chosen and
    desired columns, and the finite range its colours span (`surface.surface_image`)."""
    out = tick.output
    field = (
        out.hard_field.potential[shown]
        if out.hard_field is not None
        else render.gather_values(out.hard_potential, tick.frame.labels[shown])
    )
    decision = out.decision
    rgb, value_range = surface_image(
        field,
        surface,
        decision.guidance_bias + decision.control_set_bias,
        rows=shown,
        band=out.band,
        layers=layers,
    )
    _draw_lines(rgb, tick, shown.start)
    return rgb, value_range


def _draw_lines(image: np.ndarray, tick: Any, first_row: int) -> None:
    command = tick.command
    render.draw_overlay(
        image,
        band=tick.output.band,
        chosen_column=command.column,
        desired_column=command.desired_column,
        first_row=first_row,
    )


def _range_text(value_range: tuple[float, float] | None, how: str) -> str:
    if value_range is None:
        return "no finite value"
    lo, hi = value_range
    return f"{how} [{lo:.3g}, {hi:.3g}]"


class ViewsPanel:
    """The camera-space views, one tab each, in a viser panel (`gui.add_panel()`).

    Args:
        gui: the GUI API that owns `panel`.
        panel: the tabbed panel to add the tabs to.
        width_px, height_px: the size of the placeholder images.
        layers: the layers of F* to draw (the overview's checkboxes).
        gate: whether to draw a frame (`DetailGate`; default: every frame).
        surfaces: the decision surface of a tick (`SurfaceOfTick`, shared with the overview).
    """

    def __init__(
        self,
        gui: viser.GuiApi,
        panel: viser.PanelHandle,
        *,
        width_px: int = 640,
        height_px: int = 480,
        layers: Callable[[], frozenset[str]] | None = None,
        gate: Callable[[Published], bool] | None = None,
        surfaces: Callable[[Any, Params], Surface] | None = None,
    ) -> None:
        blank = render.blank(height_px, width_px)
        self._labels = render.LabelColours()
        self._blank_run: int | None = None
        self._drawn_tick: object = None
        self._drawn_layers: frozenset[str] | None = None
        self._layers = layers if layers is not None else lambda: frozenset(LAYER_RGB)
        self._gate = gate if gate is not None else lambda _: True
        self._surfaces = surfaces if surfaces is not None else SurfaceOfTick()
        self._drawn_biases: tuple[np.ndarray, np.ndarray, tuple[float, float]] | None = None

        def image(label: str) -> viser.GuiImageHandle:
            return gui.add_image(blank, label=label, format="jpeg", jpeg_quality=JPEG_QUALITY)

        def help_button(view: str) -> None:
            button = gui.add_button(
                f"colours of {view} ?", hint=LEGENDS[view], color="gray", icon=viser.Icon.HELP
            )

            def show(event: viser.GuiEvent) -> None:
                if event.client is not None:
                    event.client.add_notification(
                        f"{view}: what the colours mean",
                        LEGENDS[view],
                        color="blue",
                        auto_close_seconds=15.0,
                    )

            button.on_click(show)

        with panel.add_tab("Camera", viser.Icon.CAMERA):
            help_button("camera")
            self._gui_labels = image("labels · band (white) · chosen (green) · desired (cyan)")
            gui.add_markdown(
                "One colour per object label (same colours as the 3-D world). White lines: "
                "the horizon band; green: chosen column; dashed cyan: desired column; dotted "
                "grey: the rows the overview shows."
            )
        with panel.add_tab("τ", viser.Icon.CLOCK):
            help_button("τ")
            self._gui_tau = image("τ [s]")
            gui.add_markdown(
                f"τ per object: turbo on [0, {render.TAU_DISPLAY_MAX_S:g}] s, red = imminent; "
                "dark = +∞ (nothing approaching); light grey = receding."
            )
        with panel.add_tab("Hard F", viser.Icon.BARRIER_BLOCK):
            help_button("F")
            self._gui_hard = image("F = C_h(τ)")
            self._gui_hard_rate = image("Ḟ")
            gui.add_markdown(
                "Viridis on symlog(F) = sign·log10(1+|F|), normalised over finite values "
                "only; **magenta = −∞** (hard constraint). Rate: blue < 0 < red."
            )
        with panel.add_tab("Bias", viser.Icon.ARROWS_HORIZONTAL):
            self._gui_guidance = image("guidance bias F_B^d")
            self._gui_control_bias = image("control-set bias F_B^u")
            gui.add_markdown(
                "Bias profiles broadcast down the rows (bias fields are constant per column), "
                "viridis over the C_s range — always finite."
            )
        with panel.add_tab("F*", viser.Icon.STACK_2):
            help_button("F*")
            self._gui_combined = image("F* = w·F + F_B^d + F_B^u, band: H")
            gui.add_markdown(
                "What the controller decides on: w·F + F_B^d + F_B^u (yaw weights w, the "
                "biases), and in the band rows H after the hazard margins, the erosion and the "
                "edge memory. −∞ survives every step (magenta). Strips over the band: "
                "orange = margins, yellow = erosion, grey = edge memory; below it, red = "
                "objects on a collision course (the course cap)."
            )
        self._images = {
            "camera": self._gui_labels,
            "τ": self._gui_tau,
            "F": self._gui_hard,
            "Ḟ": self._gui_hard_rate,
            "F_B^d": self._gui_guidance,
            "F_B^u": self._gui_control_bias,
            "F*": self._gui_combined,
        }

    @property
    def images(self) -> dict[str, viser.GuiImageHandle]:
        """The image handles by view name, for tests."""
        return dict(self._images)

    def _blank_all(self, run_id: int, height_px: int, width_px: int) -> Apply | None:
        if self._blank_run == run_id:
            return None
        self._blank_run = run_id
        self._drawn_tick = None
        self._drawn_biases = None
        blank = render.blank(height_px, width_px)
        return _assign([(handle, "image", blank) for handle in self._images.values()])

    def draw(self, view: Published) -> None:
        """Draw every view of `view.tick` now (`prepare` and apply in one go)."""
        apply = self.prepare(view)
        if apply is not None:
            apply()

    def prepare(self, view: Published) -> Apply | None:
        """Colour every view of `view.tick`; return what assigns them to the handles.

        The colouring (all the numpy/OpenCV work) happens here, outside `server.atomic()`;
        the returned function only assigns (and viser JPEG-encodes) inside it, so the atomic
        window that holds back viser's outgoing messages stays short. None: nothing to draw.
        """
        tick = view.tick
        camera = view.params.camera
        if tick is None:
            return self._blank_all(view.status.run_id, camera.height_px, camera.width_px)
        self._blank_run = None
        layers = self._layers()
        if tick is self._drawn_tick and layers == self._drawn_layers:
            return None  # the same tick republished with a new status: nothing to redraw
        if not self._gate(view):
            return None
        self._drawn_tick, self._drawn_layers = tick, layers
        updates: list[tuple[Any, str, Any]] = []
        labels = tick.frame.labels
        out = tick.output
        height = labels.shape[0]
        everything = slice(0, height)

        labels_rgb = camera_image(self._labels, tick, everything)
        updates.append((self._gui_labels, "image", labels_rgb))
        tick_text = f"tick {view.status.tick_id}"
        updates.append(
            (
                self._gui_labels,
                "label",
                f"labels · band (white) · chosen (green) · desired (cyan) · {tick_text}",
            )
        )
        tau_rgb = render.gather(render.tau_colors(out.tau_s), labels)
        updates.append((self._gui_tau, "image", tau_rgb))
        updates.append((self._gui_tau, "label", f"τ [s] · {tick_text}"))

        # The hard field is a lookup of per-label tables: colour the tables, then gather.
        potential = render.symlog(out.hard_potential)
        hard_colors, hard_range = render.table_colors(potential, render.POTENTIAL_LUT)
        updates.append((self._gui_hard, "image", render.gather(hard_colors, labels)))
        updates.append(
            (
                self._gui_hard,
                "label",
                f"F = C_h(τ) · symlog, {_range_text(hard_range, 'finite')} · magenta = −∞ · "
                f"{tick_text}",
            )
        )
        rate = render.symlog(out.hard_rate)
        rate_range = render.finite_range(rate)
        extent = max(abs(rate_range[0]), abs(rate_range[1]), 1e-6) if rate_range else 1.0
        rate_colors, _ = render.table_colors(rate, render.RATE_LUT, value_range=(-extent, extent))
        rate_colors[np.isneginf(out.hard_potential)] = render.NEG_INF_RGB
        updates.append((self._gui_hard_rate, "image", render.gather(rate_colors, labels)))
        updates.append(
            (
                self._gui_hard_rate,
                "label",
                f"Ḟ · symlog, ±{extent:.3g} · magenta where F = −∞ · {tick_text}",
            )
        )

        soft = view.params.soft
        soft_range = (soft.range_min, soft.range_max)
        decision = out.decision
        biases = (decision.guidance_bias, decision.control_set_bias, soft_range)
        previous = self._drawn_biases
        # The bias profiles often stay put (steady bearing, free field): skip two JPEG encodes
        # (~1 ms each) when nothing changed.
        if (
            previous is None
            or previous[2] != soft_range
            or not (
                np.array_equal(previous[0], biases[0])
                and np.array_equal(previous[1], biases[1])
                and previous[0].shape[0] == labels.shape[1]
            )
        ):
            self._drawn_biases = biases
            for handle, profile in (
                (self._gui_guidance, decision.guidance_bias),
                (self._gui_control_bias, decision.control_set_bias),
            ):
                rgb, _ = render.rows_image(
                    profile, height, render.POTENTIAL_LUT, value_range=soft_range
                )
                updates.append((handle, "image", rgb))

        surface = self._surfaces(tick, view.params)
        combined_rgb, combined_range = surface_view(tick, surface, everything, layers)
        updates.append((self._gui_combined, "image", combined_rgb))
        updates.append(
            (
                self._gui_combined,
                "label",
                f"F* = w·F + F_B^d + F_B^u, band: H · symlog, "
                f"{_range_text(combined_range, 'finite')} · magenta = −∞ · {tick_text}",
            )
        )
        return _assign(updates)


def _assign(updates: list[tuple[Any, str, Any]]) -> Apply:
    """A function that sets each (handle, attribute, value), in order.

    An image equal to the one the handle already shows is skipped: comparing costs ~0.1 ms,
    encoding and sending ~1 ms (views of an empty road, or of objects that do not move, stay
    the same from tick to tick). Other attributes are compared by viser itself.
    """

    def apply() -> None:
        for handle, name, value in updates:
            if name == "image" and np.array_equal(handle.image, value):
                continue
            setattr(handle, name, value)

    return apply
