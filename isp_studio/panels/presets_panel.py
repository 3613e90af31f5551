"""Presets: load by name, save under a name, download, upload, and the diff to the preset.

Names are looked up in the user presets folder, then in the shipped presets; saves go to the user
folder only. Files are read and written only through `isp_studio.preset` (validation, atomic
save). Every
refusal (an invalid upload, an existing name without "overwrite", a bad name) is shown in the
panel and the current state is kept.

Overwriting needs a confirmation: saving onto an existing preset is refused unless the
"overwrite" checkbox is ticked, and the checkbox clears itself after each save, so each
overwrite is confirmed once.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
from collections.abc import Callable
from pathlib import Path

import viser

from ..isp.params import Params
from ..preset import (
    MAX_PRESET_BYTES,
    Preset,
    PresetError,
    RegressionEntry,
    Where,
    check_name,
    diff_params,
    dump_preset,
    folders_of,
    format_change,
    list_presets,
    load_preset,
    preset_from_text,
    save_preset,
)
from .commands import ParamsSlot

logger = logging.getLogger(__name__)

#: Diff lines shown before "… and N more".
DIFF_MAX_LINES = 40

_NO_PRESETS = "(no presets)"


#: What a saved preset's regression block holds: nothing, or the loaded preset's entries that
#: `isp-studio check` still passes with the values being saved (re-measured before the save).
REGRESSION_NONE = "none"
REGRESSION_CHECKED = "re-measured by check"
REGRESSION_NOTES = {
    REGRESSION_NONE: (
        "Saved without a regression block: the loaded preset's promises were measured for its "
        "own values, not for these. Choose *re-measured by check* to keep those still kept."
    ),
    REGRESSION_CHECKED: (
        "Before saving, `check` replays each regression entry of the loaded preset with the "
        "current values; only the entries that pass are written."
    ),
}


def diff_lines(baseline: Params, current: Params) -> list[str]:
    """`key: old → new` for every parameter that differs, in declaration order."""
    return [format_change(change) for change in diff_params(baseline, current)]


def _too_big(filename: str, size_bytes: int) -> str:
    return f"{filename}: {size_bytes} bytes is over the {MAX_PRESET_BYTES} byte limit of a preset"


class PresetsPanel:
    """Load, save, download and upload presets; show the diff of the current values.

    Args:
        gui: where to add the controls.
        slot: the current parameter snapshot (what is saved and diffed).
        loaded: the preset the studio started with.
        presets_dir: where presets are listed and loaded from (`Where`: a folder alone, or the
            user folder then the shipped presets); saves go to its user folder.
        on_loaded: called with a preset that was loaded, uploaded or saved: the composition
            root makes its parameters current and the baseline of the change marks.
    """

    def __init__(
        self,
        gui: viser.GuiApi,
        *,
        slot: ParamsSlot,
        loaded: Preset,
        presets_dir: Where,
        on_loaded: Callable[[Preset], None],
    ) -> None:
        self._slot = slot
        self._folders = folders_of(presets_dir)
        self._presets_dir = self._folders.user  # where saves go
        self._on_loaded = on_loaded
        self._lock = threading.Lock()  # load/save/upload callbacks may run concurrently
        self._loaded = loaded
        self._shown_diff: tuple[Params, Params] | None = None

        names = list_presets(self._folders)
        self._gui_choice = gui.add_dropdown(
            "preset",
            names or [_NO_PRESETS],
            initial_value=loaded.name if loaded.name in names else (names or [_NO_PRESETS])[0],
            hint=f"presets in {self._folders.describe()}; saved to {self._presets_dir}",
        )
        self._gui_load = gui.add_button("Load", icon=viser.Icon.FOLDER)
        self._gui_name = gui.add_text("save as", loaded.name, hint="letters, digits, _ and -")
        self._gui_description = gui.add_text("description", loaded.description)
        self._gui_overwrite = gui.add_checkbox(
            "overwrite", False, hint="confirm replacing an existing preset (clears after saving)"
        )
        self._gui_regression = gui.add_dropdown(
            "regression",
            (REGRESSION_NONE, REGRESSION_CHECKED),
            initial_value=REGRESSION_NONE,
            hint="what the saved preset promises: nothing, or the loaded preset's entries that "
            "still pass with these values",
        )
        self._gui_regression_note = gui.add_markdown(REGRESSION_NOTES[REGRESSION_NONE])
        self._gui_regression.on_update(
            lambda _: setattr(
                self._gui_regression_note,
                "content",
                REGRESSION_NOTES[self._gui_regression.value],
            )
        )
        self._gui_save = gui.add_button("Save", icon=viser.Icon.DEVICE_FLOPPY)
        self._gui_download = gui.add_button("Download YAML", icon=viser.Icon.DOWNLOAD, color="gray")
        self._gui_upload = gui.add_upload_button(
            "Upload YAML", icon=viser.Icon.UPLOAD, color="gray", mime_type=".yaml,.yml"
        )
        self._gui_status = gui.add_markdown(f"loaded **{loaded.name}**")
        self._gui_diff = gui.add_markdown("")

        self._gui_load.on_click(lambda event: self.load(self._gui_choice.value, event.client))
        self._gui_save.on_click(lambda event: self.save(event.client))
        self._gui_download.on_click(lambda event: self._download(event.client))
        self._gui_upload.on_upload(lambda event: self._upload(event.client))

    # -- public API (callbacks run these on viser's thread pool) ------------------------------

    @property
    def loaded(self) -> Preset:
        """The preset the diff is taken against."""
        with self._lock:
            return self._loaded

    @property
    def controls(self) -> dict[str, object]:
        """The handles by name (choice, load, name, description, overwrite, save, ...)."""
        return {
            "choice": self._gui_choice,
            "load": self._gui_load,
            "name": self._gui_name,
            "description": self._gui_description,
            "overwrite": self._gui_overwrite,
            "regression": self._gui_regression,
            "save": self._gui_save,
            "download": self._gui_download,
            "upload": self._gui_upload,
        }

    @property
    def save_folder(self) -> Path:
        """The user presets folder, where Save writes."""
        return self._presets_dir

    @property
    def status_text(self) -> str:
        """The status line (the last action's result or error)."""
        return self._gui_status.content

    @property
    def diff_text(self) -> str:
        """The diff markdown."""
        return self._gui_diff.content

    def load(self, name: str, client: viser.ClientHandle | None = None) -> Preset | None:
        """Load preset `name` from the presets folders; on error keep everything and say why.

        `name` comes from a client: only a preset name (never a path) is accepted, so nothing
        outside the presets folders can be read.
        """
        try:
            preset = load_preset(check_name(name), self._folders)
        except PresetError as err:
            self._error(str(err), client)
            return None
        self._set_loaded(preset)
        self._ok(f"loaded **{preset.name}**")
        return preset

    def save(self, client: viser.ClientHandle | None = None) -> Path | None:
        """Save the current parameters under the "save as" name (overwrite needs the box)."""
        with self._lock:
            loaded = self._loaded
        params = self._slot.get()
        regression, note = self._regression_block(loaded, params)
        preset = Preset(
            name=str(self._gui_name.value).strip(),
            description=str(self._gui_description.value),
            params=params,
            regression=regression,
        )
        overwrite = bool(self._gui_overwrite.value)
        try:
            path = save_preset(preset, self._folders, overwrite=overwrite)
        except PresetError as err:
            hint = (
                " — tick **overwrite** and save again to replace it" if "exists" in str(err) else ""
            )
            self._error(f"{err}{hint}", client)
            return None
        if overwrite:
            self._gui_overwrite.value = False
        self._refresh_choices(preset.name)
        self._set_loaded(dataclasses.replace(preset, source=str(path)))
        self._ok(f"saved **{preset.name}** to `{path}` · {note}")
        return path

    def _regression_block(
        self, loaded: Preset, params: Params
    ) -> tuple[tuple[RegressionEntry, ...], str]:
        """The regression block the chosen policy gives `params`, and a note saying what."""
        if self._gui_regression.value != REGRESSION_CHECKED:
            return (), "no regression block"
        from ..check import replay  # runs the simulator headless: only when asked

        candidate = dataclasses.replace(loaded, params=params)
        kept = tuple(entry for entry in loaded.regression if replay(candidate, entry).passed)
        dropped = len(loaded.regression) - len(kept)
        return kept, (
            f"regression re-measured by check: {len(kept)} of {len(loaded.regression)} "
            f"entries of {loaded.name} kept ({dropped} no longer pass)"
        )

    def refuse_upload(
        self, filename: str, size_bytes: int, client: viser.ClientHandle | None
    ) -> None:
        """Show that an upload over the size limit was dropped before it was received whole."""
        self._error(f"{_too_big(filename, size_bytes)} (upload dropped)", client)

    def upload(self, filename: str, content: bytes) -> Preset | None:
        """Apply an uploaded preset file (validated; an error keeps the current state)."""
        if len(content) > MAX_PRESET_BYTES:
            self._error(_too_big(filename, len(content)), None)
            return None
        try:
            preset = preset_from_text(content, source=filename or "<upload>")
        except PresetError as err:
            self._error(str(err), None)
            return None
        self._set_loaded(preset)
        self._gui_name.value = preset.name
        self._ok(f"uploaded **{preset.name}** (not saved yet)")
        return preset

    def current_yaml(self) -> str:
        """The current parameters as a preset file (what Download sends)."""
        with self._lock:
            loaded = self._loaded
        name = str(self._gui_name.value).strip() or loaded.name
        params = self._slot.get()
        preset = Preset(
            name=name,
            description=str(self._gui_description.value),
            params=params,
            regression=self._regression_block(loaded, params)[0],
        )
        return dump_preset(preset)

    # -- display thread ----------------------------------------------------------------------

    def on_params(self, params: Params) -> None:
        """Show the diff of `params` against the loaded preset."""
        baseline = self.loaded.params
        if self._shown_diff == (baseline, params):
            return
        self._shown_diff = (baseline, params)
        lines = diff_lines(baseline, params)
        if not lines:
            self._gui_diff.content = f"**diff** to {self.loaded.name}: none"
            return
        shown = "\n".join(f"- `{line}`" for line in lines[:DIFF_MAX_LINES])
        more = (
            f"\n- … and {len(lines) - DIFF_MAX_LINES} more" if len(lines) > DIFF_MAX_LINES else ""
        )
        self._gui_diff.content = f"**diff** to {self.loaded.name} ({len(lines)}):\n{shown}{more}"

    # -- helpers -----------------------------------------------------------------------------

    def _set_loaded(self, preset: Preset) -> None:
        with self._lock:
            self._loaded = preset
        self._on_loaded(preset)
        self.on_params(self._slot.get())

    def _refresh_choices(self, selected: str) -> None:
        names = list_presets(self._folders) or [_NO_PRESETS]
        self._gui_choice.options = tuple(names)
        if selected in names:
            self._gui_choice.value = selected

    def _download(self, client: viser.ClientHandle | None) -> None:
        if client is None:
            return
        name = str(self._gui_name.value).strip() or "preset"
        client.send_file_download(f"{name}.yaml", self.current_yaml().encode("utf-8"))

    def _upload(self, client: viser.ClientHandle | None) -> None:
        uploaded = self._gui_upload.value
        preset = self.upload(uploaded.name, uploaded.content)
        if preset is None and client is not None:
            client.add_notification(
                "Upload refused", self.status_text.strip("*⚠ "), color="red", auto_close_seconds=6.0
            )

    def _ok(self, text: str) -> None:
        self._gui_status.content = text

    def _error(self, text: str, client: viser.ClientHandle | None) -> None:
        logger.info("preset: %s", text)
        self._gui_status.content = f"**⚠ {text}**"
        if client is not None:
            client.add_notification("Preset", text, color="red", auto_close_seconds=6.0)
