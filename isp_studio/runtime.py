"""The closed loop without any UI: world step + camera + pipeline + metrics.

`Session(params, scenario, seed)` owns one world, the pipeline state and the run's metrics; one
`tick()` is one control period. The studio runs a Session on its sim thread; `isp-studio run`,
`isp-studio check` and the tests run it headless. Nothing here imports viser.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from . import sim2d
from .isp.control import Command
from .isp.frame import Frame
from .isp.params import Params
from .isp.pipeline import PipelineOutput, PipelineState, initial_state, run_pipeline

#: τ_true window over which `tau_rel_error_median` and `tau_rel_error_p90` are taken
#: (the `run --json` contract: 0 < τ_true <= 10 s).
TAU_ERROR_MAX_S = 10.0

#: Below this speed [m/s] the ego counts as at rest for `stopped_short`.
STOPPED_SPEED_MPS = 0.05

#: Metric keys of `Metrics.to_dict`, in the order `isp-studio run --json` prints them.
METRIC_KEYS = (
    "scenario",
    "preset",
    "seed",
    "agents",
    "collisions",
    "reached_goal",
    "time_to_goal_s",
    "min_ttc_s",
    "min_clearance_m",
    "path_length_m",
    "frames",
    "sim_time_s",
    "wall_time_s",
    "pipeline_ms_median",
    "pipeline_ms_p95",
    "tau_rel_error_median",
    "tau_rel_error_p90",
    "stopped_short",
)


class _Mirror:
    """A float64 array holding the values of an append-only list, extended by what was appended
    since the last call (a different list, or a shorter one, starts it again)."""

    def __init__(self) -> None:
        self._buffer = np.empty(256, dtype=np.float64)
        self._size = 0
        self._of: list[float] | None = None

    def of(self, values: list[float]) -> np.ndarray:
        """The array of `values` (a view: valid until the next call; do not change it)."""
        if values is not self._of or len(values) < self._size:
            self._of, self._size = values, 0
        new = len(values) - self._size
        if new:
            if len(values) > self._buffer.size:
                grown = np.empty(max(len(values), 2 * self._buffer.size), dtype=np.float64)
                grown[: self._size] = self._buffer[: self._size]
                self._buffer = grown
            self._buffer[self._size : len(values)] = values[self._size :]
            self._size = len(values)
        return self._buffer[: self._size]


@dataclass
class Metrics:
    """What one run achieved so far. Owned and updated by the Session's thread."""

    scenario: str
    preset: str
    seed: int
    agents: int | None
    collisions: int = 0
    reached_goal: bool = False
    time_to_goal_s: float = math.inf
    min_ttc_s: float = math.inf
    min_clearance_m: float = math.inf
    path_length_m: float = 0.0
    frames: int = 0
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0
    pipeline_ms: list[float] = field(default_factory=list)
    #: (τ_true, τ_est) of every visible approaching object with 0 < τ_true <= 10 s, per frame.
    tau_pairs: list[tuple[float, float]] = field(default_factory=list)
    #: The ego's speed after the last tick [m/s] (0 before the first).
    speed_mps: float = 0.0
    # The errors of the default window, for `to_dict` at every studio tick: recomputing all of
    # them took ~0.4 ms a tick late in a crowd run, twice. Extended with the pairs appended to
    # `_pairs` since (the Session only appends); another list starts them again.
    _errors: list[float] = field(default_factory=list, init=False, repr=False, compare=False)
    _pairs: list[tuple[float, float]] | None = field(
        default=None, init=False, repr=False, compare=False
    )
    _errors_of: int = field(default=0, init=False, repr=False, compare=False)
    # float64 copies of `_errors` and `pipeline_ms`, for the order statistics of `to_dict`:
    # converting both whole lists at every studio tick made `to_dict` take 0.66 ms late in a
    # crowd run (0.31 with the copies), growing with the run. Same values in the same order,
    # so the statistics are identical.
    _errors_array: _Mirror = field(default_factory=_Mirror, init=False, repr=False, compare=False)
    _ms_array: _Mirror = field(default_factory=_Mirror, init=False, repr=False, compare=False)

    def tau_rel_errors(self, lo_s: float = 0.0, hi_s: float = TAU_ERROR_MAX_S) -> list[float]:
        """|τ_est − τ_true|/τ_true of every pair with lo_s < τ_true <= hi_s, in frame order.

        An infinite estimate gives an infinite error; the list is empty when no pair is in the
        window.
        """
        return list(self._window(lo_s, hi_s))

    def _window(self, lo_s: float, hi_s: float) -> list[float]:
        # The errors in the window, the cached list itself for the default one (do not change).
        pairs = self.tau_pairs
        if (lo_s, hi_s) != (0.0, TAU_ERROR_MAX_S):
            return _errors(pairs, lo_s, hi_s)
        if pairs is not self._pairs or len(pairs) < self._errors_of:
            self._errors, self._pairs, self._errors_of = [], pairs, 0
        self._errors += _errors(pairs[self._errors_of :], lo_s, hi_s)
        self._errors_of = len(pairs)
        return self._errors

    def tau_rel_error_median(self, lo_s: float = 0.0, hi_s: float = TAU_ERROR_MAX_S) -> float:
        """Median of `tau_rel_errors(lo_s, hi_s)`; NaN when there are none."""
        errors = self._window_array(lo_s, hi_s)
        return float(np.median(errors)) if errors.size else math.nan

    def tau_rel_error_p90(self, lo_s: float = 0.0, hi_s: float = TAU_ERROR_MAX_S) -> float:
        """90th percentile of `tau_rel_errors(lo_s, hi_s)`; NaN when there are none.

        The percentile is the smallest error that at least 90 % of the errors do not exceed
        (numpy's "inverted_cdf": always one of the errors, never an interpolation, so an
        infinite error gives +inf and never NaN).
        """
        errors = self._window_array(lo_s, hi_s)
        if not errors.size:
            return math.nan
        return float(np.percentile(errors, 90, method="inverted_cdf"))

    def _window_array(self, lo_s: float, hi_s: float) -> np.ndarray:
        errors = self._window(lo_s, hi_s)
        if (lo_s, hi_s) != (0.0, TAU_ERROR_MAX_S):
            return np.asarray(errors, dtype=np.float64)
        return self._errors_array.of(errors)

    @property
    def stopped_short(self) -> bool:
        """The run so far ended at rest short of the goal without touching anything.

        True when at least one tick ran, there was no collision, the goal was not reached and
        the ego's speed after the last tick is below `STOPPED_SPEED_MPS` (what a cul-de-sac
        promises: it stops in front of the trap rather than driving into it).
        """
        return (
            self.frames > 0
            and self.collisions == 0
            and not self.reached_goal
            and self.speed_mps < STOPPED_SPEED_MPS
        )

    def to_dict(self) -> dict[str, Any]:
        """The metrics with the keys of METRIC_KEYS (non-finite numbers stay floats)."""
        ms = self._ms_array.of(self.pipeline_ms) if self.pipeline_ms else np.array([math.nan])
        return {
            "scenario": self.scenario,
            "preset": self.preset,
            "seed": self.seed,
            "agents": self.agents,
            "collisions": self.collisions,
            "reached_goal": self.reached_goal,
            "time_to_goal_s": self.time_to_goal_s,
            "min_ttc_s": self.min_ttc_s,
            "min_clearance_m": self.min_clearance_m,
            "path_length_m": self.path_length_m,
            "frames": self.frames,
            "sim_time_s": self.sim_time_s,
            "wall_time_s": self.wall_time_s,
            "pipeline_ms_median": float(np.median(ms)),
            "pipeline_ms_p95": float(np.percentile(ms, 95)),
            "tau_rel_error_median": self.tau_rel_error_median(),
            "tau_rel_error_p90": self.tau_rel_error_p90(),
            "stopped_short": self.stopped_short,
        }


def _errors(pairs: list[tuple[float, float]], lo_s: float, hi_s: float) -> list[float]:
    return [abs(est - true) / true for true, est in pairs if lo_s < true <= hi_s]


@dataclass(frozen=True)
class Tick:
    """One tick's results, immutable, handed to whoever displays them."""

    frame: Frame
    output: PipelineOutput
    command: Command
    snapshot: sim2d.WorldSnapshot
    metrics: dict[str, Any]


class Session:
    """One closed-loop run: a world, the pipeline state and the metrics.

    Args:
        params: the parameter snapshot; replace it between ticks with `set_params`.
        scenario: one of `sim2d.SCENARIOS`.
        seed: seeds the world's one generator: same seed, same run, bit for bit.
        agents: agent count for scenarios that take one (crowd).
        preset: the preset name, for the metrics only.
        full: build the full-frame fields every tick (the studio) or only the band (headless).
        perturbation: a negligible change to the world's initial state, applied after the
            scenario is built (`isp-studio check --perturb`); None leaves the world exactly as
            the scenario and seed make it, so the run is bit-identical to one without it.

    Raises:
        sim2d.UnknownScenarioError: for an unknown scenario.
    """

    def __init__(
        self,
        params: Params,
        scenario: str,
        seed: int = 0,
        *,
        agents: int | None = None,
        preset: str = "default",
        full: bool = False,
        perturbation: sim2d.Perturbation | None = None,
    ) -> None:
        self.scenario = scenario
        self.seed = seed
        self.agents = agents
        self.full = full
        self.perturbation = perturbation
        self._params = params
        self.world = sim2d.make_world(
            scenario, seed=seed, params=params, agents=agents, perturbation=perturbation
        )
        self._state: PipelineState = initial_state(params.perception.window_frames)
        #: The pipeline state the last tick started from (what `redecide` runs it on again).
        self._state_before: PipelineState = self._state
        self.metrics = Metrics(scenario=scenario, preset=preset, seed=seed, agents=agents)
        self.last: Tick | None = None

    @property
    def params(self) -> Params:
        """The parameter snapshot the next tick uses."""
        return self._params

    def set_params(self, params: Params) -> None:
        """Use `params` from the next tick on (the world takes its vehicle and camera parts)."""
        self._params = params
        self.world.set_params(params)

    @property
    def done(self) -> bool:
        """The goal is reached or the scenario's time limit has passed."""
        return self.world.done

    def tick(self) -> Tick:
        """Render the camera, run the pipeline, apply the command and step the world once."""
        start = time.perf_counter()
        params = self._params
        frame = self.world.frame()
        self._state_before = self._state
        output = run_pipeline(frame, params, self._state, full=self.full)
        self._state = output.state
        command = output.command
        self.world.step(command.steer_rad, command.accel)
        self._update_metrics(frame, output)
        self.metrics.wall_time_s += time.perf_counter() - start
        tick = Tick(
            frame=frame,
            output=output,
            command=command,
            snapshot=self.world.snapshot() if self.full else None,  # type: ignore[arg-type]
            metrics=self.metrics.to_dict() if self.full else {},
        )
        self.last = tick
        return tick

    def redecide(self, params: Params) -> Tick:
        """The last tick again with `params`: same frame and pipeline state, nothing stepped.

        The world, the pipeline state, the metrics and `last` stay as they are; the returned
        Tick shares the last tick's frame, snapshot and metrics, with the output and command
        `params` give (the studio's Hold: the effect of a parameter on one moment).

        Raises:
            RuntimeError: before the first tick.
        """
        last = self.last
        if last is None:
            raise RuntimeError("no tick to redecide yet")
        output = run_pipeline(last.frame, params, self._state_before, full=self.full)
        return replace(last, output=output, command=output.command)

    def run(self, *, duration_s: float | None = None) -> dict[str, Any]:
        """Tick until done (or `duration_s` of simulated time) and return the metrics dict."""
        limit = math.inf if duration_s is None else duration_s
        while not self.done and self.metrics.sim_time_s < limit - 1e-9:
            self.tick()
        return self.metrics.to_dict()

    def _update_metrics(self, frame: Frame, output: PipelineOutput) -> None:
        m, world = self.metrics, self.world
        m.frames += 1
        m.sim_time_s = world.t_s
        m.collisions = world.collisions
        m.path_length_m = world.path_length_m
        m.speed_mps = world.speed_mps
        m.pipeline_ms.append(output.timings_ms["total"])
        m.min_ttc_s = min(m.min_ttc_s, world.true_ttc_s())
        m.min_clearance_m = min(m.min_clearance_m, world.clearance_m())
        if world.reached_goal and not m.reached_goal:
            m.reached_goal = True
            m.time_to_goal_s = world.t_s
        for label, tau_true in frame.true_tau_s.items():
            if 0.0 < tau_true <= TAU_ERROR_MAX_S and label < output.tau_s.shape[0]:
                # Every estimate counts, an infinite one and the first-seen placeholder too.
                m.tau_pairs.append((tau_true, float(output.tau_s[label])))
