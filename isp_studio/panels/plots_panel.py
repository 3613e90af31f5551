"""uPlot charts: the per-column profiles of a tick, and live C_h / C_s curves of the parameters.

uPlot cannot draw infinities, so every `-inf` is clipped to a floor before plotting, and the
chart says so:

- profiles: the floor is the lowest finite value of the potential profiles minus 5 % of their
  span (at least 1), written in the chart title;
- C_h: the curve is cut at the potential it has 10 % of the plotted half-width away from the
  range, and the `-inf` interval [range_min, range_max] is shaded magenta from that floor up.

The y axis of the profiles uses uPlot's arcsinh scale (`distr: 4`): potentials near a hard
range reach -1e3 and below while the biases stay within ±50, and a linear axis would flatten
the biases.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import viser

from ..isp.params import Params, ShapeSection
from ..isp.transforms import hard_constraint, soft_constraint
from .commands import Published

#: Plotted -inf samples sit this fraction of the finite span below the lowest finite value.
FLOOR_MARGIN = 0.05
#: Samples per constraint curve.
CURVE_SAMPLES = 400
#: The shaded -inf interval of C_h, and -inf markers.
NEG_INF_FILL = "rgba(255, 0, 255, 0.25)"

_X_SCALE = {"x": {"time": False, "auto": True}}


def clip_neg_inf(values: np.ndarray, floor: float) -> np.ndarray:
    """`values` as float64 with every -inf replaced by `floor` (for plotting only)."""
    out = np.asarray(values, dtype=np.float64).copy()
    out[np.isneginf(out)] = floor
    return out


def plot_floor(*profiles: np.ndarray) -> float:
    """The value -inf is drawn at: the lowest finite value minus FLOOR_MARGIN of the span."""
    finite = np.concatenate([p[np.isfinite(p)] for p in profiles])
    if finite.size == 0:
        return -1.0
    lo, hi = float(finite.min()), float(finite.max())
    return lo - max(FLOOR_MARGIN * (hi - lo), 1.0)


def _spike(width: int, column: int, lo: float, hi: float) -> np.ndarray:
    """A marker series: `lo` everywhere, `hi` at `column` (nothing if the column is outside)."""
    out = np.full(width, lo)
    if 0 <= column < width:
        out[column] = hi
    return out


#: The chosen and desired columns' spikes on the accel axis, the last two series of every
#: profile chart (`_spike` draws them).
CHOSEN_SERIES = {"label": "chosen", "stroke": "#2f9e44", "width": 2.0, "scale": "accel"}
DESIRED_SERIES = {
    "label": "desired",
    "stroke": "#1c7ed6",
    "width": 1.0,
    "scale": "accel",
    "dash": (3.0, 3.0),
}


def add_profile_plot(
    gui: viser.GuiApi,
    series: tuple[dict, ...],
    *,
    title: str,
    width_px: int,
    accel_label: str,
    aspect: float = 1.3,
    y_label: str = "potential (arcsinh axis)",
    y_scale: dict | None = None,
) -> viser.GuiUplotHandle:
    """A uPlot chart over the image columns: potentials on an arcsinh axis (left), the
    series with `"scale": "accel"` on a fixed [-1.1, 1.1] axis (right), zeros to start."""
    x = np.arange(width_px, dtype=np.float64)
    zeros = np.zeros(width_px)
    return gui.add_uplot(
        data=(x, *([zeros] * (len(series) - 1))),
        series=series,  # type: ignore[arg-type]
        title=title,
        scales={
            # The columns, fixed: with an automatic x scale the page now and then kept no x
            # range at all after a pause (uPlot's x min and max null), and the chart stayed
            # empty, axes drawn, until the page was reloaded.
            "x": {"time": False, "auto": False, "range": (0.0, float(width_px - 1))},
            "y": y_scale if y_scale is not None else {"distr": 4, "asinh": 1.0},
            "accel": {"auto": False, "range": (-1.1, 1.1)},
        },
        axes=(
            {"label": "image column (0 = left)"},
            {"label": y_label},
            {"side": 1, "scale": "accel", "label": accel_label, "grid": {"show": False}},
        ),
        aspect=aspect,
    )


class ProfilesPanel:
    """Per-column profiles of the band (Algorithms 1 and 2) as one uPlot chart."""

    _SERIES = (
        {"label": "column"},
        {"label": "band p", "stroke": "#4dabf7", "width": 1.5},
        {"label": "eroded M_θ", "stroke": "#f08c00", "width": 1.5},
        {"label": "H", "stroke": "#e8590c", "width": 2.5},
        {"label": "guidance F_B^d", "stroke": "#37b24d", "width": 1.0, "dash": (6.0, 4.0)},
        {"label": "control set F_B^u", "stroke": "#ae3ec9", "width": 1.0, "dash": (2.0, 3.0)},
        {"label": "a_max", "stroke": "#868e96", "width": 1.5, "scale": "accel"},
        CHOSEN_SERIES,
        DESIRED_SERIES,
    )

    def __init__(
        self,
        gui: viser.GuiApi,
        panel: viser.PanelHandle,
        *,
        width_px: int = 640,
        gate: Callable[[Published], bool] | None = None,
    ) -> None:
        self._drawn_tick: object = None
        self._gate = gate if gate is not None else lambda _: True
        with panel.add_tab("Profiles", viser.Icon.CHART_LINE):
            self._gui_note = gui.add_markdown("band profiles")
            self._gui_plot = add_profile_plot(
                gui,
                self._SERIES,
                title="band profiles",
                width_px=width_px,
                accel_label="a_max / markers",
            )
            gui.add_markdown(
                "Band profile p (min or mean over the band), eroded M_θ, H = M_θ + F_B^d + "
                "F_B^u, the bias profiles and a_max (right axis). Green spike: chosen "
                "column; blue: desired. **−∞ is drawn at the floor given above the chart.**"
            )

    @property
    def note(self) -> str:
        """The line above the chart as last drawn (tick, the −∞ floor)."""
        return self._gui_note.content

    def draw(self, view: Published) -> None:
        """Plot the profiles of `view.tick` (when the gate lets this frame through)."""
        tick = view.tick
        if tick is None or tick is self._drawn_tick or not self._gate(view):
            return
        self._drawn_tick = tick
        cset = tick.output.control_set
        decision = tick.output.decision
        command = tick.command
        band, eroded, h = cset.band_potential, cset.eroded_potential, decision.h_profile
        floor = plot_floor(band, eroded, h)
        width = band.shape[0]
        self._gui_plot.data = (
            np.arange(width, dtype=np.float64),
            clip_neg_inf(band, floor),
            clip_neg_inf(eroded, floor),
            clip_neg_inf(h, floor),
            np.asarray(decision.guidance_bias, dtype=np.float64),
            np.asarray(decision.control_set_bias, dtype=np.float64),
            np.asarray(cset.a_max, dtype=np.float64),
            _spike(width, command.column, -1.1, 1.1),
            _spike(width, command.desired_column, -1.1, 1.0),
        )
        blocked = " · BLOCKED" if command.blocked else ""
        # In a markdown line, not the chart's title: a title changing every frame rebuilt the
        # uPlot chart, which under load was left drawing every series over x = 0..1.
        self._gui_note.content = (
            f"band profiles · tick {view.status.tick_id} · −∞ drawn at {floor:.4g}{blocked}"
        )


def hard_curve(shape: ShapeSection, samples: int = CURVE_SAMPLES) -> dict[str, np.ndarray | float]:
    """C_h sampled around its range: x, clipped y, the -inf shading series and the floor."""
    lo, hi = shape.range_min, shape.range_max
    half = max(2.0 * (hi - lo), 2.0)
    x = np.linspace(lo - half, hi + half, samples)
    # The exact ends and their neighbours make the shaded interval's edges vertical.
    eps = half * 1e-6
    x = np.unique(np.concatenate([x, [lo - eps, lo, hi, hi + eps]]))
    y, _ = hard_constraint(x, shape.shape())
    distance = 0.1 * half
    floor = shape.translation - shape.alpha * distance ** (-shape.beta)
    ceiling = shape.translation + 0.1 * (shape.translation - floor)
    inside = (x >= lo) & (x <= hi)
    return {
        "x": x,
        "y": np.maximum(np.where(np.isneginf(y), floor, y), floor),
        "shade": np.where(inside, ceiling, floor),
        "floor": floor,
        "ceiling": ceiling,
    }


def soft_curve(shape: ShapeSection, samples: int = CURVE_SAMPLES) -> dict[str, np.ndarray]:
    """C_s sampled over the width where it moves from range_min to range_max."""
    mid = 0.5 * (shape.range_min + shape.range_max)
    centre = shape.translation + mid
    # (1 + e^z)^(-1/β) has settled within ~1e-3 of its ends for z beyond 7β (low side) and
    # -(7 + |ln β|) (high side); z = -α(x - centre).
    half = max(7.0 * shape.beta, 7.0 + abs(math.log(shape.beta))) / shape.alpha
    x = np.linspace(centre - half, centre + half, samples)
    y, _ = soft_constraint(x, shape.shape())
    return {
        "x": x,
        "y": np.asarray(y, dtype=np.float64),
        "lo": np.full(samples, shape.range_min),
        "hi": np.full(samples, shape.range_max),
    }


class CurvesPanel:
    """Live C_h, C_s and Γ_u curves for the current parameters (the report's Figs. 2 and 3)."""

    def __init__(self, gui: viser.GuiApi, panel: viser.PanelHandle, params: Params) -> None:
        self._shown: tuple[object, ...] | None = None
        with panel.add_tab("C_h / C_s", viser.Icon.MATH_FUNCTION):
            hard = hard_curve(params.hard)
            self._gui_hard = gui.add_uplot(
                data=(hard["x"], hard["y"], hard["shade"]),  # type: ignore[arg-type]
                series=(
                    {"label": "τ [s]"},
                    {"label": "C_h(τ)", "stroke": "#1c7ed6", "width": 2.0},
                    {
                        "label": "−∞ interval",
                        "stroke": "rgba(255,0,255,0.6)",
                        "width": 0.5,
                        "fill": NEG_INF_FILL,
                        "fillTo": float(hard["floor"]),
                    },  # type: ignore
                ),
                title=self._hard_title(params),
                scales={
                    **_X_SCALE,
                    "y": {"auto": False, "range": (hard["floor"], hard["ceiling"])},
                },
                axes=({"label": "τ [s]"}, {"label": "potential"}),
                aspect=1.8,
            )
            self._gui_soft = self._soft_plot(gui, params.soft, "C_s (bias values)", "bias value")
            self._gui_accel = self._soft_plot(
                gui, params.control.accel_shape, "Γ_u: a_max(u)", "u = k_p·p + k_d·ṗ"
            )
            gui.add_markdown(
                "Curves follow the parameters live. C_h is cut at its floor near the range; "
                "the shaded interval is −∞ (a hard constraint)."
            )

    @staticmethod
    def _hard_title(params: Params) -> str:
        h = params.hard
        return (
            f"C_h · α={h.alpha:g} β={h.beta:g} t={h.translation:g} "
            f"range [{h.range_min:g}, {h.range_max:g}] s"
        )

    @staticmethod
    def _soft_title(shape: ShapeSection, name: str) -> str:
        return (
            f"{name} · α={shape.alpha:g} β={shape.beta:g} t={shape.translation:g} "
            f"range [{shape.range_min:g}, {shape.range_max:g}]"
        )

    def _soft_plot(
        self, gui: viser.GuiApi, shape: ShapeSection, name: str, x_label: str
    ) -> viser.GuiUplotHandle:
        curve = soft_curve(shape)
        return gui.add_uplot(
            data=(curve["x"], curve["y"], curve["lo"], curve["hi"]),
            series=(
                {"label": x_label},
                {"label": name.split(" ")[0], "stroke": "#e8590c", "width": 2.0},
                {"label": "range_min", "stroke": "#868e96", "dash": (4.0, 4.0)},
                {"label": "range_max", "stroke": "#868e96", "dash": (4.0, 4.0)},
            ),
            title=self._soft_title(shape, name),
            scales=_X_SCALE,  # type: ignore[arg-type]
            axes=({"label": x_label}, {"label": "value"}),
            aspect=1.8,
        )

    def on_params(self, params: Params) -> None:
        """Redraw the curves when a shape they depend on changed."""
        key = (params.hard, params.soft, params.control.accel_shape)
        if key == self._shown:
            return
        self._shown = key
        hard = hard_curve(params.hard)
        self._gui_hard.data = (hard["x"], hard["y"], hard["shade"])  # type: ignore[assignment]
        self._gui_hard.series = (
            self._gui_hard.series[0],
            self._gui_hard.series[1],
            {**self._gui_hard.series[2], "fillTo": float(hard["floor"])},  # type: ignore
        )
        self._gui_hard.scales = {
            **_X_SCALE,
            "y": {"auto": False, "range": (hard["floor"], hard["ceiling"])},
        }
        self._gui_hard.title = self._hard_title(params)
        for handle, shape, name in (
            (self._gui_soft, params.soft, "C_s (bias values)"),
            (self._gui_accel, params.control.accel_shape, "Γ_u: a_max(u)"),
        ):
            curve = soft_curve(shape)
            handle.data = (curve["x"], curve["y"], curve["lo"], curve["hi"])
            handle.title = self._soft_title(shape, name)
