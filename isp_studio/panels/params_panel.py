"""One control per declared parameter, generated from `params.declarations()`.

Nothing here names a parameter: the folders, the kind of control, its bounds, step, unit and hint
all come from the declarations (one declaration per parameter, in `isp/params.py`). A change swaps
the one `Params` snapshot in the `ParamsSlot` (validated by `Params.replace`); an invalid value is
refused, the error is shown, and the control goes back to the last good value. The sim thread picks
the new snapshot up on its next tick.

Which control a leaf gets (`control_kind`):

- closed choices → dropdown; booleans → checkbox;
- a number with both bounds and a step, and at most `SLIDER_MAX_STEPS` steps between them →
  slider with exactly the declared `lo`, `hi` and `step`;
- any other number (e.g. the generic ±1000 shape bounds at step 0.1, 20 000 steps, where one
  slider pixel would jump tens of steps) → number input with the declared bounds and step.

An open bound (`alpha > 0`) is still the control's end point: the control mirrors the
declaration, and picking the excluded end is refused by validation like any other invalid
value (the error names the rule).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Literal

import viser

from ..isp.params import Leaf, ParamError, Params, declarations, from_flat
from .commands import ParamsSlot

logger = logging.getLogger(__name__)

#: A bounded number gets a slider when (hi - lo) / step is at most this; else a number input.
#: 1000 steps on a ~300 px slider is ~3 steps a pixel: drag for coarse, arrow keys for fine.
SLIDER_MAX_STEPS = 1000

#: Marks a control whose value differs from the loaded preset.
CHANGED_MARK = " •"

ControlKind = Literal["slider", "number", "dropdown", "checkbox"]

#: Folder titles per top-level section (and the nested accel shape), in display order.
SECTION_TITLES: Mapping[str, str] = MappingProxyType(
    {
        "hard": "Hard constraint C_h (on τ)",
        "soft": "Soft constraint C_s (biases)",
        "control": "Controller",
        "control.accel_shape": "Accel shape Γ_u",
        "perception": "Perception (τ)",
        "camera": "Camera",
        "vehicle": "Vehicle",
    }
)


def control_kind(leaf: Leaf) -> ControlKind:
    """The kind of control `leaf` gets (the rule of the module docstring)."""
    spec = leaf.spec
    if spec.choices is not None:
        return "dropdown"
    if leaf.kind is bool:
        return "checkbox"
    if spec.lo is not None and spec.hi is not None and spec.step:
        if (spec.hi - spec.lo) / spec.step <= SLIDER_MAX_STEPS + 1e-9:
            return "slider"
    return "number"


def control_label(leaf: Leaf) -> str:
    """The label: the leaf's name with its unit, e.g. `range_max [s]`."""
    name = leaf.path.rsplit(".", 1)[-1]
    return f"{name} [{leaf.spec.unit}]" if leaf.spec.unit else name


def control_hint(leaf: Leaf) -> str:
    """The hover text: the declared help plus the valid range."""
    spec = leaf.spec
    if spec.lo is None and spec.hi is None:
        return spec.help
    lo = "-∞" if spec.lo is None else f"{spec.lo:g}"
    hi = "∞" if spec.hi is None else f"{spec.hi:g}"
    left = "(" if spec.lo_open else "["
    right = ")" if spec.hi_open else "]"
    return f"{spec.help} — valid {left}{lo}, {hi}{right} ({leaf.path})"


def section_of(path: str) -> str:
    """The folder a leaf lives in: `control.accel_shape` for its leaves, else the top section."""
    parts = path.split(".")
    return ".".join(parts[:2]) if len(parts) > 2 else parts[0]


def _number(leaf: Leaf, value: Any) -> int | float:
    return int(value) if leaf.kind is int else float(value)


@dataclass
class _Control:
    leaf: Leaf
    handle: Any  # a viser input handle
    label: str
    changed: bool = False


class ParamsPanel:
    """Every declared parameter as a control, grouped by section, with reset and change marks.

    Args:
        gui: where to add the folders (the caller's container context is used).
        slot: the parameter snapshot the controls edit.
        baseline: the loaded preset's parameters (what "reset" returns to and changes are
            marked against).
    """

    def __init__(self, gui: viser.GuiApi, slot: ParamsSlot, baseline: Params) -> None:
        self._gui = gui
        self._slot = slot
        self._baseline = baseline
        self._baseline_lock = threading.Lock()
        self._controls: dict[str, _Control] = {}
        self._folders: dict[str, Any] = {}
        self._folder_titles: dict[str, str] = {}
        self._shown_changed: dict[str, int] = {}
        current = slot.get().flat()

        self._gui_summary = gui.add_markdown("All parameters as in the preset.")
        self._gui_error = gui.add_markdown("", visible=False)
        self._gui_reset_all = gui.add_button("Reset all to preset", hint="every section")
        self._gui_reset_all.on_click(lambda _: self.reset(None))

        by_section: dict[str, list[Leaf]] = {}
        for leaf in declarations():
            by_section.setdefault(section_of(leaf.path), []).append(leaf)
        top_level = [s for s in by_section if "." not in s]
        for section in top_level:
            title = SECTION_TITLES.get(section, section)
            folder = gui.add_folder(title, expand_by_default=section == "hard")
            self._folders[section] = folder
            self._folder_titles[section] = title
            with folder:
                self._add_section(section, by_section[section], current)
                for nested in (s for s in by_section if s.startswith(section + ".")):
                    nested_title = SECTION_TITLES.get(nested, nested)
                    sub = gui.add_folder(nested_title, expand_by_default=False)
                    self._folders[nested] = sub
                    self._folder_titles[nested] = nested_title
                    with sub:
                        self._add_section(nested, by_section[nested], current)

    # -- construction ------------------------------------------------------------------------

    def _add_section(self, section: str, leaves: list[Leaf], current: dict[str, Any]) -> None:
        for leaf in leaves:
            self._controls[leaf.path] = self._add_control(leaf, current[leaf.path])
        button = self._gui.add_button(
            "Reset section", hint=f"reset {section}.* to the preset", color="gray"
        )
        button.on_click(lambda _, section=section: self.reset(section))

    def _add_control(self, leaf: Leaf, value: Any) -> _Control:
        gui, spec = self._gui, leaf.spec
        label, hint = control_label(leaf), control_hint(leaf)
        kind = control_kind(leaf)
        if kind == "dropdown":
            handle = gui.add_dropdown(label, spec.choices or (), initial_value=value, hint=hint)
        elif kind == "checkbox":
            handle = gui.add_checkbox(label, bool(value), hint=hint)
        elif kind == "slider":
            assert spec.lo is not None and spec.hi is not None and spec.step is not None
            handle = gui.add_slider(
                label,
                min=_number(leaf, spec.lo),
                max=_number(leaf, spec.hi),
                step=_number(leaf, spec.step),
                initial_value=_number(leaf, value),
                hint=hint,
            )
        else:
            handle = gui.add_number(
                label,
                _number(leaf, value),
                min=None if spec.lo is None else _number(leaf, spec.lo),
                max=None if spec.hi is None else _number(leaf, spec.hi),
                step=None if spec.step is None else _number(leaf, spec.step),
                hint=hint,
            )
        control = _Control(leaf, handle, label)
        handle.on_update(lambda event, path=leaf.path: self._on_value(path, event))
        return control

    # -- callbacks (viser's thread pool) -------------------------------------------------------

    def _on_value(self, path: str, event: viser.GuiEvent) -> None:
        control = self._controls[path]
        value = control.handle.value
        if control.leaf.kind in (int, float):
            value = _number(control.leaf, value)
        if _same(self._slot.get().flat()[path], value):
            # Our own revert (or a sync after reset/load) echoing back: nothing to do, and the
            # error of the refused value it reverted must stay visible.
            return
        try:
            self._slot.update(lambda params: _replaced(params, path, value))
        except ParamError as err:
            good = self._slot.get().flat()[path]
            logger.info("refused %s = %r: %s", path, value, err)
            self._show_error(f"Refused: {err} (kept {good!r})")
            if event.client is not None:
                event.client.add_notification(
                    "Invalid parameter", str(err), color="red", auto_close_seconds=5.0
                )
            # Put the control back on the last good value; its callback then sees no change.
            control.handle.value = good
            return
        self._show_error(None)

    def _show_error(self, text: str | None) -> None:
        if text is None:
            if self._gui_error.visible:
                self._gui_error.visible = False
            return
        self._gui_error.content = f"**⚠ {text}**"
        self._gui_error.visible = True

    # -- public API ----------------------------------------------------------------------------

    @property
    def controls(self) -> Mapping[str, Any]:
        """The viser handle of every declared leaf, by dotted path (read-only)."""
        return MappingProxyType({path: c.handle for path, c in self._controls.items()})

    @property
    def error_text(self) -> str | None:
        """The shown refusal message, or None when the last change was accepted."""
        return self._gui_error.content if self._gui_error.visible else None

    @property
    def summary_text(self) -> str:
        """The "N changed" summary."""
        return self._gui_summary.content

    @property
    def baseline(self) -> Params:
        """The preset's parameters that reset returns to."""
        with self._baseline_lock:
            return self._baseline

    def set_baseline(self, baseline: Params) -> None:
        """Change what reset returns to and changes are marked against (a preset was loaded)."""
        with self._baseline_lock:
            self._baseline = baseline
        self.refresh(self._slot.get())

    def apply(self, params: Params) -> None:
        """Make `params` the snapshot and move every control to its value."""
        self._slot.set(params)
        self._sync_controls(params)

    def reset(self, section: str | None) -> None:
        """Reset one section (dotted prefix, e.g. `hard` or `control.accel_shape`) or all."""
        baseline = self.baseline.flat()
        if section is None:
            target = self.baseline
        else:
            prefix = section + "."

            def reset_section(params: Params) -> Params:
                flat = params.flat()
                flat.update({k: v for k, v in baseline.items() if k.startswith(prefix)})
                return from_flat(flat)

            try:
                target = self._slot.update(reset_section)
            except ParamError as err:
                # A section reset can break a cross-field rule with an edited neighbour; say so.
                self._show_error(f"Cannot reset {section}: {err}")
                return
        self._show_error(None)
        self.apply(target)

    def refresh(self, params: Params) -> None:
        """Mark changed controls and update the summary (the display thread calls this)."""
        baseline = self.baseline.flat()
        current = params.flat()
        changed_paths = [p for p in self._controls if current[p] != baseline[p]]
        changed = set(changed_paths)
        for path, control in self._controls.items():
            is_changed = path in changed
            if is_changed != control.changed:
                control.changed = is_changed
                control.handle.label = control.label + (CHANGED_MARK if is_changed else "")
        for section, folder in self._folders.items():
            count = sum(1 for p in changed_paths if section_of(p) == section)
            if self._shown_changed.get(section, 0) != count:
                self._shown_changed[section] = count
                title = self._folder_titles[section]
                folder.label = f"{title} ({count} changed)" if count else title
        if changed_paths:
            names = ", ".join(f"`{p}`" for p in changed_paths[:8])
            more = f" and {len(changed_paths) - 8} more" if len(changed_paths) > 8 else ""
            self._gui_summary.content = (
                f"**{len(changed_paths)} changed** from the preset ({CHANGED_MARK.strip()}): "
                f"{names}{more} — values in Presets ▸ diff"
            )
        else:
            self._gui_summary.content = "All parameters as in the preset."

    def _sync_controls(self, params: Params) -> None:
        values = params.flat()
        for path, control in self._controls.items():
            value = values[path]
            if control.handle.value != value:
                # Runs the control's callback here; it finds the slot already equal: no-op.
                control.handle.value = value


def _same(old: Any, new: Any) -> bool:
    """Equal values of the same type (so True does not pass for 1, nor 1 for 1.0)."""
    return type(old) is type(new) and old == new


def _replaced(params: Params, path: str, value: Any) -> Params:
    """`params` with `path` set to `value`; the same object when nothing changes."""
    if _same(params.flat()[path], value):
        return params
    return params.replace(path, value)
