"""`isp-studio tune` and `compare` (`isp_studio.tuning`): the search space from the declarations,
promises as constraints, reproducible and resumable studies, worker processes sharing a journal
file or a real PostgreSQL server, a worker killed mid-trial, the written preset, compare.

The studies are tiny (2-8 trials) on open_road with a 96×64 camera: one full run is about
0.3 s here, one cut to 3 s of simulated time about 0.1 s.
"""

from __future__ import annotations

import contextlib
import json
import os
import pwd
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import optuna
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from optuna.trial import TrialState
from waiting import wait_until

from isp_studio import cli
from isp_studio.isp.params import declarations
from isp_studio.preset import PRESETS_DIR_ENV, load_preset
from isp_studio.runtime import Session
from isp_studio.tuning import paths, space, tune
from isp_studio.tuning.storage import WORKER_ATTR, journal_path, open_storage

CAMERA = "camera: {width_px: 96, height_px: 64}\n"


def write_base(folder: Path, name: str, regression: str, extra: str = "") -> Path:
    path = folder / f"{name}.yaml"
    path.write_text(
        f"schema_version: 1\nname: {name}\ndescription: test base\n{CAMERA}{extra}"
        f"regression:\n{regression}",
        encoding="utf-8",
    )
    return path


#: open_road cut to 4 s: 12 m of path in that time needs a cruise speed above about 4.1 m/s.
CUT = (
    "- {scenario: open_road, seed: 100, duration_s: 4,"
    " expect: {collisions: 0, path_length_m: '>=12'}}\n"
)
#: open_road cut to 3 s: cheap runs that never reach the goal.
SHORT = "- {scenario: open_road, seed: 100, duration_s: 3, expect: {collisions: 0}}\n"


@pytest.fixture
def data_home(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A private user data folder (platformdirs reads XDG_DATA_HOME; workers inherit it), whose
    `presets` is the user presets folder (where tune writes and every command looks names up)."""
    home = tmp_path / "data"
    monkeypatch.setenv("XDG_DATA_HOME", str(home))
    monkeypatch.setenv(PRESETS_DIR_ENV, str(home / "isp-studio" / "presets"))
    return home / "isp-studio"


def load(study_name: str, url: str | None = None, storage=None) -> optuna.Study:
    """The study, from `storage` if given (one connection for many loads), else a new one."""
    storage = storage or open_storage(url, study_name, paths.studies_dir())
    return optuna.load_study(study_name=study_name, storage=storage)


def finished(study: optuna.Study) -> list[optuna.trial.FrozenTrial]:
    return study.get_trials(states=(TrialState.COMPLETE, TrialState.PRUNED))


# ----------------------------------------------------------------------------------------------
# The search space


LEAVES = {leaf.path: leaf for leaf in declarations()}


@settings(max_examples=25, deadline=None)
@given(st.sets(st.sampled_from(space.tunable_keys()), min_size=1), st.integers(0, 2**31))
def test_the_space_follows_the_declarations_and_every_sample_is_valid(keys, seed) -> None:
    dims = space.search_space(sorted(keys))
    assert [d.path for d in dims] == [p for p in LEAVES if p in keys]  # declaration order
    for dim in dims:
        spec = LEAVES[dim.path].spec
        if spec.choices is not None:
            assert dim.choices == spec.choices
            continue
        assert dim.log == spec.log
        assert (dim.low > spec.lo) if spec.lo_open else (dim.low >= spec.lo)
        assert (dim.high < spec.hi) if spec.hi_open else (dim.high <= spec.hi)
        assert dim.low < dim.high
        if dim.log:
            assert dim.low > 0.0
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=seed))
    trial = study.ask()
    params = space.suggest(trial, dims, load_preset("default").params)  # validates on build
    flat = params.flat()
    for dim in dims:
        value = flat[dim.path]
        if dim.choices is not None:
            assert value in dim.choices
        else:
            assert dim.low <= value <= dim.high
            assert isinstance(value, LEAVES[dim.path].kind)


def test_default_all_and_narrowed_spaces() -> None:
    dims, text = space.parse_params(None)
    assert [d.path for d in dims] == [p for p in LEAVES if p in space.DEFAULT_KEYS]
    assert set(space.DEFAULT_KEYS) <= set(space.tunable_keys())
    everything, _ = space.parse_params("all")
    assert not any(d.path.startswith(space.ROBOT_KEYS) for d in everything)
    assert {d.path for d in everything} >= {"control.band_reduce", "perception.estimator"}
    (k_p,), text = space.parse_params("control.k_p=0.5:2")
    assert (k_p.low, k_p.high, k_p.log) == (0.5, 2.0, True)
    assert text == "control.k_p=0.5:2.0"
    with pytest.raises(ValueError, match=r"did you mean control\.k_p"):
        space.parse_params("control.kp")
    with pytest.raises(ValueError, match="inside"):
        space.parse_params("control.k_p=0:200")
    with pytest.raises(ValueError, match="a choice cannot be narrowed"):
        space.parse_params("control.band_reduce=0:1")


# ----------------------------------------------------------------------------------------------
# One worker, in this process: constraints, the result, reproducibility, resume


def tune_args(base: Path, name: str, *more: str) -> list[str]:
    return ["tune", str(base), "--name", name, "--seeds", "0", "--no-progress", *more]


def test_constraints_count_broken_promises_and_the_best_feasible_trial_is_written(
    tmp_path: Path, data_home: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    base = write_base(tmp_path, "base", CUT)
    args = ["--params", "vehicle.cruise_speed_mps=1:12", "--trials", "4", "--workers", "1"]
    assert cli.main(tune_args(base, "fast", *args)) == 0

    study = load("fast")
    trials = study.get_trials(states=(TrialState.COMPLETE,))
    key = "open_road: path_length_m >=12"
    assert all(set(t.constraints) == {"open_road: collisions 0", key} for t in trials)
    # Each constraint is the number of runs that broke the promise: replay every trial's run.
    params = load_preset(str(base)).params
    for trial in trials:
        run = Session(
            params.replace("vehicle.cruise_speed_mps", trial.params["vehicle.cruise_speed_mps"]),
            "open_road",
            0,
        ).run(duration_s=4)
        assert trial.constraints[key] == float(run["path_length_m"] < 12)
        assert trial.value == pytest.approx(tune.run_cost("open_road", run))
    feasible = [t for t in trials if all(v <= 0 for v in t.constraints.values())]
    assert feasible and len(feasible) < len(trials)  # this seeded study has both kinds
    best = min(feasible, key=lambda t: t.value)

    written = load_preset(str(data_home / "presets" / "fast.yaml"))
    assert written.params.vehicle.cruise_speed_mps == pytest.approx(
        best.params["vehicle.cruise_speed_mps"], rel=1e-3
    )
    assert written.params.camera == params.camera  # untuned keys are the base's
    for words in (
        "from base",
        "study fast",
        "vehicle.cruise_speed_mps",
        "seeds 0",
        f"#{best.number}",
    ):
        assert words in written.description
    (entry,) = written.regression
    assert (entry.scenario, entry.seed) == ("open_road", 100)
    assert {m: str(e) for m, e in entry.expect.items()} == {
        "collisions": "0",
        "path_length_m": ">=12",
    }
    assert entry.duration_s == 4
    # The written preset's block passed check --perturb 5 (its table is in the output).
    out = capsys.readouterr().out
    assert f"trial #{best.number} " in out and "1 native + 5 perturbed replays" in out
    assert re.search(r"\nfast\s+open_road\s+100\s+-\s+PASS\s+6/6\n", out)
    assert "1 passed, 0 failed" in out
    assert out.rstrip().endswith(f"wrote {data_home / 'presets' / 'fast.yaml'}")


def test_nothing_is_written_when_the_held_out_check_fails(
    tmp_path: Path, data_home: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import isp_studio.check

    calls = []
    monkeypatch.setattr(isp_studio.check, "run_check", lambda refs, **kw: calls.append(refs) or 1)
    base = write_base(tmp_path, "base", SHORT)
    assert cli.main(tune_args(base, "never", "--trials", "3", "--workers", "1")) == 1
    assert len(calls) == tune.CANDIDATES  # the three best feasible trials, each refused
    assert not (data_home / "presets" / "never.yaml").exists()


def test_a_one_worker_study_is_reproducible_and_resumes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    base = write_base(tmp_path, "base", SHORT)

    def study(trials: int) -> list[tuple[int, dict, float]]:
        config = tune.make_config(str(base), "same", seeds=[0], trials=trials)
        done = tune.run_study(config, workers=1, progress=False)
        return [(t.number, t.params, t.value) for t in done.trials]

    runs = []
    for home in ("one", "two"):
        monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / home))
        runs.append(study(3))
    assert runs[0] == runs[1]
    assert len({tuple(sorted(p.items())) for _, p, _ in runs[0]}) == 3

    # Resume: the same study with more trials adds trials, keeps the first ones.
    trials = study(4)
    assert trials[:3] == runs[1]
    assert len(finished(load("same"))) == 4
    assert len({tuple(sorted(p.items())) for _, p, _ in trials}) == 4  # nothing replayed

    # Other settings on the same study: refused, nothing run.
    capsys.readouterr()
    assert cli.main(tune_args(base, "same", "--params", "control.k_p", "--trials", "6")) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "started with other settings" in err
    assert len(load("same").trials) == 4

    # The report of it: the trials, no importance to measure (every value is the same here).
    assert cli.main(["tune", "--report", "--study", "same"]) == 0
    out = capsys.readouterr().out
    assert "trials: 4 complete" in out
    assert "every complete trial has the same value" in out


def test_the_report_ranks_importances_and_writes_plots(
    data_home: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A study whose value depends on x only, in the journal file of its name."""
    storage = open_storage(None, "synthetic", paths.studies_dir())
    study = optuna.create_study(
        study_name="synthetic", storage=storage, sampler=optuna.samplers.RandomSampler(seed=1)
    )

    def objective(trial: optuna.Trial) -> float:
        x, _ = trial.suggest_float("x", -1, 1), trial.suggest_float("y", -1, 1)
        trial.set_constraint("promise", 0.0 if x < 0.9 else 1.0)
        return x * x

    study.optimize(objective, n_trials=20)
    assert cli.main(["tune", "--report", "--study", "synthetic"]) == 0
    out = capsys.readouterr().out
    lines = out.split("parameter importances")[1].splitlines()[1:3]
    assert [line.split()[0] for line in lines] == ["x", "y"]
    best = out.split("feasible trials")[1].splitlines()[1]
    assert best.split()[0] == f"#{study.best_trial.number}"
    for suffix in ("history", "parallel"):
        png = paths.studies_dir() / f"synthetic-{suffix}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert png.stat().st_size > 10_000
    assert cli.main(["tune", "--report", "--study", "missing"]) == 2


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--params", "control.kp"], "did you mean control.k_p"),
        (["--seeds", "95-105"], "tuned on seeds 0-99"),
        (["--storage", "sqlite:///x.db"], "expected postgresql+psycopg://"),
        (["--study", "../up"], "--study: must match"),
        (["--name", "default"], "is a shipped preset"),
    ],
)
def test_bad_input_is_one_line_and_exit_code_2(
    tmp_path: Path, data_home: Path, capsys: pytest.CaptureFixture[str], args, message
) -> None:
    base = write_base(tmp_path, "base", SHORT)
    argv = ["tune", str(base), "--name", "x", "--trials", "1", *args]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err and "Traceback" not in err


def test_compare_bad_input_is_one_line_and_exit_code_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    base = write_base(tmp_path, "base", SHORT)
    for argv, message in (
        (["compare", "missing", str(base)], "no preset named 'missing'"),
        (["compare", str(base), str(base), "--scenarios", "moon"], "unknown scenario 'moon'"),
        (["compare", str(base), str(base), "--seeds", "5-1"], "is empty"),
    ):
        assert cli.main(argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and message in err and "Traceback" not in err


# ----------------------------------------------------------------------------------------------
# Worker processes: a shared journal file, a real PostgreSQL server, a worker killed mid-trial


@contextlib.contextmanager
def tune_process(base: Path, name: str, trials: int, *more: str) -> Iterator[subprocess.Popen[str]]:
    """`isp-studio tune` with 2 workers, 4 open_road seeds of 3 s per trial (about 0.5 s).

    Killed and its pipes closed on the way out if the test failed first (an open pipe left
    behind is a ResourceWarning, an error when pytest collects it at exit).
    """
    argv = [sys.executable, "-m", "isp_studio.cli", "tune", str(base), "--name", name]
    argv += ["--seeds", "0-3", "--trials", str(trials), "--workers", "2", "--no-progress"]
    argv += ["--params", "vehicle.cruise_speed_mps=4:6", *more]
    with subprocess.Popen(
        argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    ) as process:
        try:
            yield process
        finally:
            if process.poll() is None:
                process.kill()
            process.communicate()


def kill_a_worker_mid_trial(
    process: subprocess.Popen[str], name: str, url: str | None, storage=None
) -> int:
    """SIGKILL the worker of the first running trial; return that trial's number."""

    def running() -> optuna.trial.FrozenTrial | None:
        try:
            study = load(name, url, storage)
        except KeyError:  # not created yet
            return None
        trials = study.get_trials(states=(TrialState.RUNNING,))
        return next((t for t in trials if WORKER_ATTR in t.user_attrs), None)

    trial = wait_until(
        running,
        60.0,
        pause=lambda: time.sleep(0.05),
        describe=lambda: process.stderr.read() if process.poll() is not None else "",
    )
    host, _, pid = trial.user_attrs[WORKER_ATTR].rpartition(":")
    assert host == socket.gethostname() and int(pid) != process.pid
    os.kill(int(pid), signal.SIGKILL)
    return trial.number


def check_killed_study(
    process, name: str, url: str | None, killed: int, trials: int, storage=None
) -> None:
    out, err = process.communicate(timeout=120)
    assert process.returncode == 0, err
    assert f"ended with code -9; its trials failed: #{killed};" in err
    assert "wrote " in out
    study = load(name, url, storage)
    states = {t.number: t.state for t in study.trials}
    assert states[killed] == TrialState.FAIL
    # Every trial recorded once, numbered 0..n-1, none left running, none lost.
    assert sorted(states) == list(range(len(states)))
    assert TrialState.RUNNING not in states.values()
    assert trials <= len(finished(study)) <= trials + 1
    workers = {t.user_attrs[WORKER_ATTR] for t in study.trials}
    assert len(workers) >= 2


@pytest.mark.slow
def test_two_workers_share_a_journal_file_and_survive_a_killed_one(
    tmp_path: Path, data_home: Path
) -> None:
    base = write_base(tmp_path, "base", SHORT)
    storage = open_storage(None, "journal", paths.studies_dir())  # the file the workers share
    with tune_process(base, "journal", 3) as process:
        killed = kill_a_worker_mid_trial(process, "journal", None, storage)
        check_killed_study(process, "journal", None, killed, 3, storage)
    assert journal_path("journal", paths.studies_dir()).stat().st_size > 0


def _postgres_bin() -> Path:
    found = sorted(Path("/usr/lib/postgresql").glob("*/bin/initdb"))
    assert found, "Debian's postgresql is missing: scripts/test.sh installs it"
    return found[-1].parent


@pytest.fixture(scope="module")
def postgres_url():
    """A real PostgreSQL server on a free loopback port, as the `postgres` user (initdb refuses
    root), in a temporary folder it owns; stopped and removed at the end."""
    bindir = _postgres_bin()
    folder = Path(tempfile.mkdtemp(prefix="isp-pg-"))
    folder.chmod(0o755)  # mkdtemp makes 0700: the postgres user must traverse it
    data, sockets = folder / "data", folder / "sockets"
    as_user: list[str] = []
    for sub in (data, sockets):
        sub.mkdir()
    if os.geteuid() == 0:
        as_user = ["runuser", "-u", "postgres", "--"]
        for sub in (data, sockets):
            shutil.chown(sub, pwd.getpwnam("postgres").pw_uid)
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]

    def run(*argv: str) -> None:
        subprocess.run([*as_user, *argv], check=True, capture_output=True, timeout=60)

    run(str(bindir / "initdb"), "-D", str(data), "-A", "trust", "--no-sync", "-U", "postgres")
    options = f"-p {port} -k {sockets} -c listen_addresses=127.0.0.1 -c fsync=off"
    run(
        str(bindir / "pg_ctl"),
        "-D",
        str(data),
        "-l",
        str(sockets / "server.log"),
        "-w",
        "-o",
        options,
        "start",
    )
    try:
        run(str(bindir / "createdb"), "-h", "127.0.0.1", "-p", str(port), "-U", "postgres", "isp")
        yield f"postgresql+psycopg://postgres@127.0.0.1:{port}/isp"
    finally:
        run(str(bindir / "pg_ctl"), "-D", str(data), "-m", "fast", "-w", "stop")
        shutil.rmtree(folder, ignore_errors=True)


@pytest.mark.slow
def test_two_workers_share_a_postgres_study_and_survive_a_killed_one(
    tmp_path: Path, data_home: Path, postgres_url: str
) -> None:
    base = write_base(tmp_path, "base", SHORT)
    with tune_process(base, "pg", 3, "--storage", postgres_url) as process:
        storage = open_storage(postgres_url, "pg", paths.studies_dir())
        try:
            killed = kill_a_worker_mid_trial(process, "pg", postgres_url, storage)
            check_killed_study(process, "pg", postgres_url, killed, 3, storage)
        finally:
            storage.engine.dispose()  # close the pooled connections before the server stops
    assert not journal_path("pg", paths.studies_dir()).exists()  # nothing in a journal file


# Opens the storage at a wall-clock instant (argv: url, instant) and lists its studies.
_OPEN_AT_ONCE = """
import sys, time
from pathlib import Path
from isp_studio.tuning.storage import open_storage
url, instant = sys.argv[1], float(sys.argv[2])
time.sleep(max(0.0, instant - time.time()))
print(len(open_storage(url, "race", Path(".")).get_all_studies()))
"""


@pytest.mark.slow
def test_workers_reaching_a_new_database_at_once_all_open_it(postgres_url: str) -> None:
    # Without the schema lock, 4 processes started at once on a fresh database failed 2, 3
    # and 1 of 4 in 3 rounds, with UniqueViolation or DuplicateTable.
    import psycopg

    server = postgres_url.removeprefix("postgresql+psycopg://").rsplit("/", 1)[0]
    for round_ in range(2):
        name = f"fresh{round_}"
        with psycopg.connect(f"postgresql://{server}/isp", autocommit=True) as connection:
            connection.execute(f"CREATE DATABASE {name}")
        url = f"postgresql+psycopg://{server}/{name}"
        instant = time.time() + 4.0  # after every interpreter has imported Optuna
        argv = [sys.executable, "-c", _OPEN_AT_ONCE, url, str(instant)]
        workers = [
            subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            for _ in range(4)
        ]
        results = [(w.communicate(timeout=120), w.returncode) for w in workers]
        assert [(code, out.strip()) for (out, _), code in results] == [(0, "0")] * 4, [
            err.strip().splitlines()[-1:] for (_, err), _ in results
        ]


# ----------------------------------------------------------------------------------------------
# compare


def test_compare_shows_the_difference_and_fails_when_b_breaks_a_promise(
    tmp_path: Path, data_home: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    a = write_base(tmp_path, "steady", CUT, "vehicle: {cruise_speed_mps: 5.0}\n")
    b = write_base(tmp_path, "brisk", CUT, "vehicle: {cruise_speed_mps: 6.0}\n")
    c = write_base(tmp_path, "crawl", CUT, "vehicle: {cruise_speed_mps: 2.0}\n")
    argv = ["compare", str(a), str(b), "--seeds", "100", "--workers", "1", "--no-progress"]
    assert cli.main(argv) == 0
    out = capsys.readouterr().out
    row = next(line for line in out.splitlines() if "path length median" in line)
    a_m, b_m, delta = (float(cell) for cell in row.strip("| ").split("|")[2:5])
    assert b_m > a_m >= 12 and delta == pytest.approx(b_m - a_m, abs=2e-3)
    assert "B keeps every promise A keeps" in out
    plot = Path(out.rsplit("wrote ", 1)[1].strip())
    assert plot.parent == data_home / "compare"
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    # At 2 m/s the ego covers less than the 12 m A promises in 4 s: exit 1, the run named.
    assert cli.main(["compare", str(a), str(c), "--seeds", "100", "--workers", "1", "--json"]) == 1
    document = json.loads(capsys.readouterr().out)
    (broken,) = document["broken"]
    assert (broken["scenario"], broken["seed"]) == ("open_road", 100)
    assert broken["promise"] == "path_length_m >=12"
    assert broken["a_value"] >= 12 > broken["b_value"]
    rows = {row["metric"]: row for row in document["rows"]}
    assert rows["runs that broke a promise"] == {
        "scenario": "open_road",
        "metric": "runs that broke a promise",
        "a": 0,
        "b": 1,
        "delta": 1,
    }
    assert document["differing"] == []  # same outcome: no contact, no goal, not stopped


# ----------------------------------------------------------------------------------------------
# The studio's Tune panel


@pytest.fixture
def studio(tmp_path: Path, data_home: Path):
    import threading

    import viser

    from isp_studio.preset import Preset, save_preset
    from isp_studio.server import Studio, quiet_websockets

    quiet_websockets()
    folder = tmp_path / "presets"
    folder.mkdir()
    save_preset(Preset(name="small", description="small camera"), folder)
    before = set(threading.enumerate())
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    preset = load_preset(str(write_base(tmp_path, "small", SHORT)))
    built = Studio(server, preset=preset, scenario="open_road", presets_dir=folder)
    built.start()
    try:
        yield built
    finally:
        built.stop()
        server.stop()
    wait_until(lambda: set(threading.enumerate()) <= before, timeout_s=5.0)


def test_the_tune_panel_runs_a_study_off_the_sim_thread_and_loads_the_best(studio) -> None:
    panel = studio.tune_panel
    panel.controls["seeds"].value = "0-99x"
    assert not panel.start() and "refused" in panel.status_text
    panel.controls["seeds"].value = "0"
    panel.controls["params"].value = "vehicle.cruise_speed_mps=4:6"
    panel.controls["trials"].value = 3
    assert panel.start()
    assert "running" in panel.status_text and ".journal" in panel.files_text
    ticks = studio.sim.session.metrics.frames
    wait_until(lambda: "finished" in panel.status_text, 60.0, describe=lambda: panel.status_text)
    assert studio.sim.session.metrics.frames > ticks  # the sim kept ticking meanwhile
    assert panel.trials_text.startswith("3 trials, best: #")
    assert panel.trials_text.count("| complete |") == 3 and "| kept |" in panel.trials_text

    study_name = panel.files_text.split("--study ")[1].rstrip("`")
    best = tune.feasible_trials(load(study_name))[0]
    assert panel.load_best()
    assert studio.params.get().vehicle.cruise_speed_mps == pytest.approx(
        best.params["vehicle.cruise_speed_mps"], rel=1e-3
    )
    assert studio.params.get().camera.width_px == 96  # the rest is the snapshot it started from


def test_the_tune_panel_stops_a_study_and_its_trials_fail(studio) -> None:
    panel = studio.tune_panel
    panel.controls["seeds"].value = "0-3"
    panel.controls["params"].value = "vehicle.cruise_speed_mps=4:6"
    panel.controls["trials"].value = 100
    assert panel.start()
    study_name = panel.files_text.split("--study ")[1].rstrip("`")
    wait_until(lambda: "| running |" in panel.trials_text, 60.0)
    panel.stop()
    assert not panel.running and "stopped" in panel.status_text
    states = [t.state for t in load(study_name).trials]
    assert TrialState.RUNNING not in states and TrialState.FAIL in states
