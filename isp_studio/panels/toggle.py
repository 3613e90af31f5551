"""Two buttons in one place, one shown at a time: a toggle whose click does what it says.

A single button whose label flips ("Pause" ↔ "Play") and whose click flips a flag does the
opposite of what the user saw whenever the state changed just before the click arrived: the
label the page showed and the flag the server holds no longer agree. A run that ended as the
user pressed "Pause" was restarted by that press, and a recording that ended with its run as
the user pressed "Stop recording" started another (both seen in CI). Here each state has its
own button, and a button always asks for the same state: a press that arrives late asks for
the state the sim is already in, which the sim takes as a no-op. The display thread shows the
button of the state the sim reports.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import viser


@dataclass(frozen=True)
class Face:
    """How one of the two buttons looks: label, icon, colour and hover hint."""

    label: str
    icon: viser.IconName | None = None
    color: Literal["gray", "orange", "red"] | None = None
    hint: str | None = None


class ToggleButtons:
    """A button shown while `state` is False and one shown while it is True.

    Args:
        gui: where to add the two buttons (next to each other, so one takes the other's place).
        off: the button shown while the state is off; pressing it asks for on.
        on: the button shown while the state is on; pressing it asks for off.
        state: the state shown first.
        request: called from viser's thread pool with the state a press asks for.
        disabled: whether both start disabled.
    """

    def __init__(
        self,
        gui: viser.GuiApi,
        *,
        off: Face,
        on: Face,
        state: bool,
        request: Callable[[bool], None],
        disabled: bool = False,
    ) -> None:
        self._state = state
        self.off = self._add(gui, off, visible=not state, disabled=disabled)
        self.on = self._add(gui, on, visible=state, disabled=disabled)
        self.off.on_click(lambda _: request(True))
        self.on.on_click(lambda _: request(False))

    @staticmethod
    def _add(
        gui: viser.GuiApi, face: Face, *, visible: bool, disabled: bool
    ) -> viser.GuiButtonHandle:
        return gui.add_button(
            face.label,
            icon=face.icon,
            color=face.color,
            hint=face.hint,
            visible=visible,
            disabled=disabled,
        )

    def show(self, state: bool) -> None:
        """Show the button of `state` (display thread; nothing is sent if it is shown)."""
        if state == self._state:
            return
        self._state = state
        # Both in the caller's atomic() block: the page never shows both or neither.
        self.on.visible = state
        self.off.visible = not state

    @property
    def disabled(self) -> bool:
        """Whether both buttons are disabled."""
        return bool(self.off.disabled)

    @disabled.setter
    def disabled(self, value: bool) -> None:
        if bool(self.off.disabled) != value:
            self.off.disabled = value
            self.on.disabled = value
