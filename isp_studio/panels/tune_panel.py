"""The Tune panel: run an `isp-studio tune` study from the studio, watch it, load its best.

A study starts from the current parameter snapshot, with the promises of the preset the panel
was given (`tune.plan_scenarios`), on the scenarios and seeds typed in. It runs in worker
processes (`tune.run_study(spawn=True)`), started and watched by one thread of this panel, so
neither the sim thread nor viser's callbacks ever run a trial: the studio keeps its frame rate
(the workers compete for the cores, not for the interpreter). Stop terminates the workers and
fails their running trials; the study file stays, and `isp-studio tune --report --study NAME`
reads it. "Load best" puts the best feasible trial's values into the parameter snapshot (the
sliders follow it like any other change).
"""

from __future__ import annotations

import threading
import time
from typing import TYPE_CHECKING

import viser

from ..preset import Preset
from .commands import ParamsSlot

if TYPE_CHECKING:
    import optuna

    from ..tuning.tune import TuneConfig

#: Trials shown in the table, newest first.
TABLE_ROWS = 10
#: The trial table is redrawn at most this often [Hz].
TABLE_MAX_HZ = 2.0


class TunePanel:
    """Start or stop a study, a live table of its trials, load its best into the sliders.

    Args:
        gui: where to add the controls.
        slot: the parameter snapshot (the study's base, and where "load best" puts its result).
        promises_from: the preset whose regression block gives the promises (constraints).
        scenario: the scenario filled in at first.
    """

    def __init__(
        self, gui: viser.GuiApi, *, slot: ParamsSlot, promises_from: Preset, scenario: str
    ) -> None:
        self._slot = slot
        self._promises_from = promises_from
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._config: TuneConfig | None = None
        self._study: optuna.Study | None = None
        self._last_table_s = 0.0

        self._gui_scenarios = gui.add_text("scenarios", scenario, hint="comma-separated")
        self._gui_seeds = gui.add_text("seeds", "0-1", hint="A-B within 0-99")
        self._gui_params = gui.add_text(
            "params", "", hint="KEY[=LO:HI],... or all (empty: the default set)"
        )
        self._gui_trials = gui.add_number("trials", 20, min=1, max=10_000, step=1)
        self._gui_workers = gui.add_number("workers", 1, min=1, max=64, step=1)
        self._gui_start = gui.add_button("Start study", icon=viser.Icon.PLAYER_PLAY)
        self._gui_stop = gui.add_button("Stop", icon=viser.Icon.PLAYER_STOP, color="gray")
        self._gui_best = gui.add_button("Load best", icon=viser.Icon.DOWNLOAD, color="gray")
        self._gui_status = gui.add_markdown("no study")
        self._gui_trials_table = gui.add_markdown("")
        self._gui_files = gui.add_markdown("")

        self._gui_start.on_click(lambda _: self.start())
        self._gui_stop.on_click(lambda _: self.stop())
        self._gui_best.on_click(lambda _: self.load_best())

    # -- public API (callbacks run these on viser's thread pool) ------------------------------

    @property
    def controls(self) -> dict[str, object]:
        """The handles by name (scenarios, seeds, params, trials, workers, start, stop, best)."""
        return {
            "scenarios": self._gui_scenarios,
            "seeds": self._gui_seeds,
            "params": self._gui_params,
            "trials": self._gui_trials,
            "workers": self._gui_workers,
            "start": self._gui_start,
            "stop": self._gui_stop,
            "best": self._gui_best,
        }

    @property
    def status_text(self) -> str:
        """The status line."""
        return self._gui_status.content

    @property
    def trials_text(self) -> str:
        """The trial table (markdown)."""
        return self._gui_trials_table.content

    @property
    def files_text(self) -> str:
        """Where the study's files are."""
        return self._gui_files.content

    @property
    def running(self) -> bool:
        """Whether a study is running."""
        thread = self._thread
        return thread is not None and thread.is_alive()

    def start(self) -> bool:
        """Start a study with the typed settings; False (and the reason shown) if refused."""
        from ..tuning import paths
        from ..tuning.space import parse_params
        from ..tuning.sweep import parse_scenarios, parse_seed_range
        from ..tuning.tune import TuneConfig, check_seeds, plan_scenarios

        with self._lock:
            if self.running:
                self._gui_status.content = "a study is running: stop it first"
                return False
            try:
                scenarios = parse_scenarios(self._gui_scenarios.value)
                seeds = check_seeds(parse_seed_range(self._gui_seeds.value))
                dims, params_text = parse_params(self._gui_params.value.strip() or None)
            except ValueError as err:
                self._gui_status.content = f"**refused**: {err}"
                return False
            name = f"studio-{time.strftime('%Y%m%d-%H%M%S')}"
            config = TuneConfig(
                base_name=self._promises_from.name,
                base_params=self._slot.get(),
                dims=dims,
                params_text=params_text,
                plans=plan_scenarios(self._promises_from, scenarios),
                seeds=seeds,
                trials=int(self._gui_trials.value),
                study_name=name,
                studies_dir=paths.studies_dir(),
            )
            self._config, self._study = config, None
            self._stop.clear()
            workers = int(self._gui_workers.value)
            self._thread = threading.Thread(
                target=self._run, args=(config, workers), name="tune-study", daemon=True
            )
            self._thread.start()
            self._gui_status.content = (
                f"study **{name}** running: {len(dims)} parameters, {len(scenarios)} scenarios "
                f"× {len(seeds)} seeds per trial, {config.trials} trials, {workers} workers"
            )
            self._gui_files.content = (
                f"study file: `{config.studies_dir / (name + '.journal')}`  \n"
                f"report: `isp-studio tune --report --study {name}`"
            )
            return True

    def stop(self, timeout_s: float = 30.0) -> None:
        """Stop the running study (its workers are terminated) and wait for its thread."""
        self._stop.set()
        thread = self._thread
        if thread is not None:
            thread.join(timeout_s)

    def load_best(self) -> bool:
        """Put the best feasible trial's values into the parameter snapshot; False if none."""
        from ..tuning.tune import feasible_trials, trial_params

        config, study = self._config, self._study
        best = feasible_trials(study) if study is not None else []
        if config is None or not best:
            self._gui_status.content = "no feasible trial to load yet"
            return False
        self._slot.set(trial_params(config, best[0]))
        self._gui_status.content = f"loaded trial **#{best[0].number}** ({best[0].value:.2f} s)"
        return True

    # -- the study thread -----------------------------------------------------------------------

    def _run(self, config: TuneConfig, workers: int) -> None:
        from ..tuning.tune import run_study

        try:
            study = run_study(
                config,
                workers=workers,
                progress=False,
                spawn=True,
                stop=self._stop,
                on_progress=self._on_progress,
            )
        except Exception as err:  # shown, never raised into a thread nobody joins
            self._gui_status.content = f"**study failed**: {type(err).__name__}: {err}"
            return
        self._study = study
        self._draw(study)
        verb = "stopped" if self._stop.is_set() else "finished"
        self._gui_status.content = f"study **{config.study_name}** {verb}"

    def _on_progress(self, study: optuna.Study) -> None:
        self._study = study
        now = time.monotonic()
        if now - self._last_table_s >= 1.0 / TABLE_MAX_HZ:
            self._last_table_s = now
            self._draw(study)

    def _draw(self, study: optuna.Study) -> None:
        from ..tuning.tune import feasible_trials

        trials = study.get_trials(deepcopy=False)
        best = feasible_trials(study)
        rows = ["| # | state | value [s] | promises | parameters |", "|---|---|---|---|---|"]
        for trial in sorted(trials, key=lambda t: -t.number)[:TABLE_ROWS]:
            broken = [key for key, value in trial.constraints.items() if value > 0]
            kept = "kept" if trial.constraints and not broken else ""
            promises = f"broke {', '.join(broken)}" if broken else kept
            value = "" if trial.value is None else f"{trial.value:.2f}"
            values = ", ".join(
                f"{key.rsplit('.', 1)[-1]}={v:.3g}" if isinstance(v, float) else f"{key}={v}"
                for key, v in trial.params.items()
            )
            state = trial.state.name.lower()
            rows.append(f"| {trial.number} | {state} | {value} | {promises} | {values} |")
        head = (
            f"best: #{best[0].number}, {best[0].value:.2f} s" if best else "no feasible trial yet"
        )
        self._gui_trials_table.content = f"{len(trials)} trials, {head}\n\n" + "\n".join(rows)
