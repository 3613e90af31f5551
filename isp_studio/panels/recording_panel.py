"""Record / Stop, Open recording, and the replay: timeline, play/pause/step and the comparison.

Recording is the sim thread's (`Record` posts to it): the button restarts the run and records
it into the user's recordings folder; the file's name is shown while it records and after.
The replay is the `ReplaySource` thread's: its frames are re-decided with the studio's current
parameters, open loop, and the "Replay" tab shows, for the frame on the timeline, the recorded
and the re-computed decision side by side: the chosen columns on the camera view (recorded
orange, re-computed green), the same columns and both accelerations in the profiles plot, and
the blocked state in the text, with the running count of differing frames.

Callbacks only post commands; `draw` (the sim's status) runs on the display thread inside
`server.atomic()`, and `draw_replay` (a display-thread chore) prepares the replay's images
outside it and assigns them inside one.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import viser

from .. import render
from ..recording.source import (
    Close,
    Open,
    PlayReplay,
    ReplaySource,
    ReplayView,
    Seek,
    StepReplay,
)
from .commands import CommandQueue, Published, Record
from .plots_panel import _spike, add_profile_plot, clip_neg_inf, plot_floor
from .toggle import Face, ToggleButtons

#: The recorded chosen column on the replay's camera view and plot.
RECORDED_RGB = (255, 140, 0)
#: The replay's image is redrawn at most this often while it plays (JPEG encodes cost ~1 ms).
REPLAY_MAX_HZ = 15.0
_NO_FILE = "(no recording yet)"


def list_recordings(folder: Path) -> list[str]:
    """The `.mcap` files directly in `folder`, newest first (names only)."""
    try:
        files = [p for p in folder.iterdir() if p.suffix == ".mcap" and p.is_file()]
    except OSError:
        return []
    return [p.name for p in sorted(files, key=lambda p: p.stat().st_mtime, reverse=True)]


def _decision_text(command) -> str:
    if command is None:
        return "—"
    blocked = " · **BLOCKED**" if command.blocked else ""
    return f"column {command.column} · accel {command.accel:+.3f}{blocked}"


def compare_text(view: ReplayView) -> str:
    """The replay's state as markdown: frame, both decisions, the running count."""
    if view.path is None:
        lines = ["no recording open"]
    else:
        name = Path(view.path).name
        state = "playing" if view.playing else "paused"
        lines = [
            f"**{state}** `{name}` · frame {view.index + 1}/{view.frames} · t = {view.t_s:.2f} s",
            f"recorded: {_decision_text(view.recorded)}",
            f"re-computed: {_decision_text(view.recomputed)}"
            + (" (deciding…)" if view.busy else ""),
            f"**differing frames: {view.differing} of {view.compared}** "
            f"(frames 1–{view.index + 1})",
        ]
    if view.error:
        lines.append(f"**⚠ cannot open:** `{view.error}`")
    return "  \n".join(lines)


class RecordingPanel:
    """The recording and replay controls, and the "Replay" tab.

    Args:
        server: for `atomic()` around the replay's assignments.
        gui: where the controls go (inside the caller's folder).
        views: the tabbed panel that gets the "Replay" tab.
        commands: the sim thread's queue (`Record`).
        source: the replay thread.
        recordings_dir: where recordings are written and listed.
        width_px, height_px: the camera size, for the placeholders.
    """

    def __init__(
        self,
        server: viser.ViserServer,
        gui: viser.GuiApi,
        views: viser.PanelHandle,
        *,
        commands: CommandQueue,
        source: ReplaySource,
        recordings_dir: Path,
        notify: Callable[[str, str], None] | None = None,
        width_px: int = 640,
        height_px: int = 480,
    ) -> None:
        self._server = server
        self._commands = commands
        self._source = source
        self._dir = recordings_dir
        self._notify = notify
        self._shown_status: tuple[object, ...] | None = None
        self._drawn_version = -1
        self._shown_error: str | None = None
        self._last_replay_draw_s = -math.inf
        self._labels = render.LabelColours()

        self._record = ToggleButtons(
            gui,
            off=Face(
                "Record",
                viser.Icon.PLAYER_RECORD,
                "red",
                "restart the run and record it into an MCAP file (opens in Foxglove)",
            ),
            on=Face("Stop recording", viser.Icon.PLAYER_STOP, "red", "close the file"),
            state=False,
            request=lambda wanted: self._commands.post(Record(wanted)),
        )
        self._gui_record_status = gui.add_markdown(f"recordings go to `{recordings_dir}`")
        files = list_recordings(recordings_dir)
        self._gui_file = gui.add_dropdown(
            "recording",
            files or [_NO_FILE],
            hint="recordings in the folder above, newest first",
        )
        self._gui_open = gui.add_button("Open recording", icon=viser.Icon.FOLDER_OPEN)
        self._gui_timeline = gui.add_slider(
            "frame", min=0, max=1, step=1, initial_value=0, disabled=True
        )
        self._play = ToggleButtons(
            gui,
            off=Face("Play replay", viser.Icon.PLAYER_PLAY),
            on=Face("Pause replay", viser.Icon.PLAYER_PAUSE),
            state=False,
            request=lambda wanted: source.post(PlayReplay(wanted)),
            disabled=True,
        )
        self._gui_step = gui.add_button("Step frame", color="gray", disabled=True)
        self._gui_close = gui.add_button("Close recording", color="gray", disabled=True)
        self._gui_compare = gui.add_markdown(compare_text(ReplayView(version=0)))

        with views.add_tab("Replay", viser.Icon.PLAYER_TRACK_NEXT):
            # The comparison again beside the images it explains (the left column scrolls).
            self._gui_tab_compare = gui.add_markdown(compare_text(ReplayView(version=0)))
            self._gui_image = gui.add_image(
                render.blank(height_px, width_px),
                label="recorded column (orange) · re-computed (green)",
                format="jpeg",
                jpeg_quality=80,
            )
            self._gui_plot = add_profile_plot(
                gui,
                (
                    {"label": "column"},
                    {"label": "H (re-computed)", "stroke": "#e8590c", "width": 2.5},
                    {"label": "a_max", "stroke": "#868e96", "width": 1.5, "scale": "accel"},
                    {
                        "label": "recorded column",
                        "stroke": "#ff8c00",
                        "width": 3.0,
                        "scale": "accel",
                    },
                    {
                        "label": "re-computed column",
                        "stroke": "#2f9e44",
                        "width": 2.0,
                        "scale": "accel",
                    },
                    {
                        "label": "recorded accel",
                        "stroke": "#ff8c00",
                        "width": 1.5,
                        "scale": "accel",
                        "dash": (6.0, 4.0),
                    },
                    {
                        "label": "re-computed accel",
                        "stroke": "#2f9e44",
                        "width": 1.5,
                        "scale": "accel",
                        "dash": (2.0, 3.0),
                    },
                ),
                title="replay: recorded vs re-computed",
                width_px=width_px,
                accel_label="accel / columns",
            )
            gui.add_markdown(
                "The recorded frames through the pipeline with the **current** parameters, "
                "open loop. Orange: what the recording decided; green: what the current "
                "parameters decide. Dashed lines: the two accelerations (right axis)."
            )

        self._gui_open.on_click(lambda _: self._on_open())
        self._gui_timeline.on_update(lambda _: self._on_seek())
        self._gui_step.on_click(lambda _: source.post(StepReplay()))
        self._gui_close.on_click(lambda _: source.post(Close()))
        self._shown_index = 0

    @property
    def controls(self) -> dict[str, object]:
        """The handles by name, for tests."""
        return {
            "record": self._record.off,
            "stop_recording": self._record.on,
            "file": self._gui_file,
            "open": self._gui_open,
            "timeline": self._gui_timeline,
            "play": self._play.off,
            "pause": self._play.on,
            "step": self._gui_step,
            "close": self._gui_close,
            "compare": self._gui_compare,
            "record_status": self._gui_record_status,
        }

    # -- callbacks (viser's thread pool): post only ------------------------------------------

    def open(self, path: Path) -> None:
        """Open `path` in the replay (also `serve --replay`)."""
        self._source.post(Open(path))

    def _on_open(self) -> None:
        name = self._gui_file.value
        if name == _NO_FILE:
            return
        # Only names listed from the folder: a name never reaches outside it.
        if name in list_recordings(self._dir):
            self.open(self._dir / name)

    def _on_seek(self) -> None:
        index = int(self._gui_timeline.value)
        if index != self._shown_index:  # not the echo of our own assignment
            self._source.post(Seek(index))

    # -- display thread ---------------------------------------------------------------------

    def draw(self, view: Published) -> None:
        """The Record button and the recording's status (from the sim's status)."""
        status = view.status
        key = (
            status.recording,
            status.recorded,
            status.recording_error,
            status.recording_frames // 30,
        )
        if key == self._shown_status:
            return
        ended = self._shown_status is not None and self._shown_status[1] != status.recorded
        self._shown_status = key
        self._record.show(status.recording is not None)
        if status.recording is not None:
            text = (
                f"**● recording** `{Path(status.recording).name}` · "
                f"{status.recording_frames} frames"
            )
        elif status.recorded is not None:
            text = f"saved `{Path(status.recorded).name}` ({status.recording_frames} frames)"
        else:
            text = f"recordings go to `{self._dir}`"
        if status.recording_error:
            text += f"  \n**⚠ recording stopped:** `{status.recording_error}`"
        self._gui_record_status.content = text
        if ended:
            files = list_recordings(self._dir)
            self._gui_file.options = files or [_NO_FILE]
            if status.recorded is not None and Path(status.recorded).name in files:
                self._gui_file.value = Path(status.recorded).name

    def draw_replay(self) -> None:
        """Draw the replay's newest view, if there is one not drawn yet (a display chore)."""
        view = self._source.latest()
        if view.version == self._drawn_version:
            return
        now = time.monotonic()
        if view.playing and now - self._last_replay_draw_s < 1.0 / REPLAY_MAX_HZ:
            return
        self._last_replay_draw_s = now
        self._drawn_version = view.version
        image, plot, title = self._prepare(view)
        new_error = view.error if view.error != self._shown_error else None
        self._shown_error = view.error
        with self._server.atomic():
            is_open = view.path is not None
            self._play.disabled = not is_open
            for handle in (self._gui_timeline, self._gui_step, self._gui_close):
                handle.disabled = not is_open
            if is_open:
                self._gui_timeline.max = max(1, view.frames - 1)
                self._shown_index = view.index
                if self._gui_timeline.value != view.index:
                    self._gui_timeline.value = view.index
            self._play.show(view.playing)
            text = compare_text(view)
            self._gui_compare.content = text
            self._gui_tab_compare.content = text
            if image is not None:
                self._gui_image.image = image
            if plot is not None:
                self._gui_plot.data = plot
                self._gui_plot.title = title
        if new_error and self._notify is not None:
            self._notify("Cannot open the recording", new_error)

    def _prepare(self, view: ReplayView):
        if view.labels is None:
            return None, None, ""
        labels = view.labels
        image = self._labels.image(labels, int(labels.max()) + 1)
        width = labels.shape[1]
        recorded = view.recorded.column if view.recorded is not None else -1
        if 0 <= recorded < width:  # wider than the green line, so both show when they agree
            image[:, max(0, recorded - 3) : min(width, recorded + 4)] = RECORDED_RGB
        if view.recomputed is not None and view.band is not None:
            render.draw_overlay(
                image,
                band=view.band,
                chosen_column=view.recomputed.column,
                desired_column=view.recomputed.desired_column,
            )
        if view.h_profile is None or view.a_max is None or view.recomputed is None:
            return image, None, ""
        floor = plot_floor(view.h_profile)
        x = np.arange(width, dtype=np.float64)
        rec = view.recorded
        plot = (
            x,
            clip_neg_inf(view.h_profile, floor),
            view.a_max.astype(np.float64),
            _spike(width, rec.column if rec is not None else -1, -1.1, 1.1),
            _spike(width, view.recomputed.column, -1.1, 1.0),
            np.full(width, rec.accel if rec is not None else -1.1),
            np.full(width, view.recomputed.accel),
        )
        blocked = (
            f" · blocked: recorded {rec.blocked if rec is not None else '—'}, "
            f"re-computed {view.recomputed.blocked}"
        )
        return image, plot, f"frame {view.index + 1} · −∞ drawn at {floor:.4g}{blocked}"
