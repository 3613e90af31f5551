"""Re-decide recorded frames with other parameters, open loop, and compare with the recording.

Open loop: every frame goes through `run_pipeline` as it was recorded (the labels, the odometry,
the guidance), whatever the re-computed command would have done to the world. The pipeline is
deterministic on one machine, so the recording's own parameters give back every recorded
decision exactly; other parameters show, frame by frame, what they would have decided instead.

Which parameters: an explicit `Params` for every frame, or (None) the recording's own: the
snapshot recorded in force at each frame (`/decision/params`), else the attached preset, else
the defaults.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from ..isp.control import Command
from ..isp.params import Params
from ..isp.pipeline import PipelineOutput, PipelineState, initial_state, run_pipeline
from ..preset import PresetError, preset_from_text
from .reader import RecordedFrame, Recording
from .writer import RecordingError

#: Accelerations are normalised to [-1, 1]; a difference below this is the same acceleration
#: (the last bits of a float, not a different decision).
ACCEL_TOLERANCE = 1e-6


@dataclass(frozen=True)
class FrameResult:
    """One re-decided frame.

    Attributes:
        index: the frame's index in the recording.
        output: the re-computed pipeline output (`output.command` is the new command).
        recorded: the recorded command, None if the recording has none for this frame.
    """

    index: int
    output: PipelineOutput
    recorded: Command | None

    @property
    def command(self) -> Command:
        return self.output.command

    @property
    def column_differs(self) -> bool:
        return self.recorded is not None and self.recorded.column != self.command.column

    @property
    def blocked_differs(self) -> bool:
        return self.recorded is not None and self.recorded.blocked != self.command.blocked

    @property
    def accel_diff(self) -> float:
        """Re-computed minus recorded acceleration (NaN without a recorded command)."""
        if self.recorded is None:
            return math.nan
        return self.command.accel - self.recorded.accel

    @property
    def differs(self) -> bool:
        """The decision differs: another column, another blocked state or another accel."""
        return (
            self.column_differs
            or self.blocked_differs
            or (self.recorded is not None and abs(self.accel_diff) > ACCEL_TOLERANCE)
        )


@dataclass
class Tally:
    """Running counts over the frames re-decided so far."""

    frames: int = 0
    compared: int = 0
    column_differs: int = 0
    blocked_differs: int = 0
    accel_sq_sum: float = 0.0
    differing: list[int] = field(default_factory=list)

    def add(self, result: FrameResult) -> None:
        self.frames += 1
        if result.recorded is None:
            return
        self.compared += 1
        self.column_differs += result.column_differs
        self.blocked_differs += result.blocked_differs
        self.accel_sq_sum += result.accel_diff**2
        if result.differs:
            self.differing.append(result.index)

    def to_dict(self) -> dict[str, Any]:
        """The `replay --json` keys (fractions and the RMS are None when nothing was compared)."""
        n = self.compared
        return {
            "frames": self.frames,
            "compared_frames": n,
            "chosen_column_differs_frac": self.column_differs / n if n else None,
            "accel_rms_diff": math.sqrt(self.accel_sq_sum / n) if n else None,
            "blocked_differs_frac": self.blocked_differs / n if n else None,
            "differing_frames": len(self.differing),
            "differing_frame_indices": list(self.differing),
        }


def recorded_params(recording: Recording) -> Params:
    """The parameters the recording started with: its attached preset, else the defaults.

    Raises:
        RecordingError: the attached preset does not load.
    """
    if recording.preset_yaml is None:
        return Params()
    try:
        return preset_from_text(recording.preset_yaml, source=f"{recording.path} (preset)").params
    except PresetError as err:
        raise RecordingError(str(err)) from None


class Replay:
    """Re-decides a recording frame by frame (`advance`), keeping a running tally.

    Only the re-computed commands are kept (`commands`); each frame's full pipeline output is
    returned by `advance` for the caller to keep what it shows.

    Args:
        recording: what to replay.
        params: the parameters for every frame, or None for the recording's own.
    """

    def __init__(self, recording: Recording, params: Params | None = None) -> None:
        self.recording = recording
        self.params = params
        self._fallback = recorded_params(recording) if params is None else params
        self._state: PipelineState | None = None
        #: The re-computed command of every frame re-decided so far, in frame order.
        self.commands: list[Command] = []
        self.tally = Tally()

    @property
    def done(self) -> bool:
        return len(self.commands) == len(self.recording.frames)

    def params_at(self, frame: RecordedFrame) -> Params:
        """The parameters frame `frame` is re-decided with."""
        if self.params is not None:
            return self.params
        return frame.params if frame.params is not None else self._fallback

    def advance(self) -> FrameResult:
        """Re-decide the next frame; raises IndexError when every frame is done."""
        recorded = self.recording.frames[len(self.commands)]
        params = self.params_at(recorded)
        if self._state is None:
            self._state = initial_state(params.perception.window_frames)
        output = run_pipeline(recorded.frame(), params, self._state, full=False)
        self._state = output.state
        result = FrameResult(recorded.index, output, recorded.command)
        self.commands.append(result.command)
        self.tally.add(result)
        return result

    def run(self) -> Tally:
        """Re-decide every remaining frame; returns the tally."""
        while not self.done:
            self.advance()
        return self.tally
