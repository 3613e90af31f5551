"""`isp-studio check | diff | import-ros | run` behaviour, and the replay of every shipped preset.

The replay (`test_shipped_preset_regression`) is parametrised at collection time over every
(preset file, regression entry) in isp_studio/shipped_presets/; it is marked `slow`.
"""

from __future__ import annotations

import io
import re
import subprocess
import sys
import types
from pathlib import Path

import pytest

from isp_studio import check, cli, sim2d
from isp_studio import preset as presets
from isp_studio.check import EntryResult, Outcome, replay, run_check
from isp_studio.isp.params import Params
from isp_studio.preset import (
    SHIPPED_PRESETS_DIR,
    Expectation,
    Preset,
    PresetError,
    RegressionEntry,
    list_presets,
    load_preset,
    save_preset,
)

ROS_DIR = Path(__file__).parent / "data" / "ros"
ROS_FIELD = ROS_DIR / "isp_field_params.yaml"
ROS_CONTROLLER = ROS_DIR / "controller_params.yaml"

SCENARIOS = sim2d.SCENARIOS
#: Presets are tuned on seeds 0-99 only; their regression blocks replay seeds beyond.
TUNING_SEEDS = range(100)


def entry(scenario: str = "open_road", seed: int = 0, **expect: Expectation) -> RegressionEntry:
    return RegressionEntry(scenario, seed, expect=types.MappingProxyType(expect))


def stderr_line(captured) -> str:
    """The one line the CLI printed on stderr."""
    lines = captured.err.splitlines()
    assert len(lines) == 1, captured.err
    assert "Traceback" not in captured.err
    return lines[0]


# ----------------------------------------------------------------------------------------------
# The command line


def test_diff_prints_the_changed_keys(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    save_preset(Preset(name="a"), tmp_path)
    changed = Params().replace("control.k_p", 2.5).replace("control.band_reduce", "mean")
    save_preset(Preset(name="b", params=changed), tmp_path)
    code = cli.main(["diff", str(tmp_path / "a.yaml"), str(tmp_path / "b.yaml")])
    assert code == 0
    assert capsys.readouterr().out.splitlines() == [
        "control.k_p: 1 → 2.5",
        "control.band_reduce: min → mean",
    ]
    assert cli.main(["diff", str(tmp_path / "a.yaml"), str(tmp_path / "a.yaml")]) == 0
    assert capsys.readouterr().out == "a and a have the same parameters\n"


def test_diff_prints_values_exactly_so_different_values_never_look_alike(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    save_preset(Preset(name="a", params=Params().replace("soft.alpha", 0.02)), tmp_path)
    save_preset(Preset(name="b", params=Params().replace("soft.alpha", 0.0200001)), tmp_path)
    assert cli.main(["diff", str(tmp_path / "a.yaml"), str(tmp_path / "b.yaml")]) == 0
    assert capsys.readouterr().out.splitlines() == ["soft.alpha: 0.02 → 0.0200001"]


def test_check_of_an_invalid_preset_exits_2_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "broken.yaml"
    bad.write_text("schema_version: 1\nhard: {alpha: -1}\n")
    assert cli.main(["check", str(bad), "--no-progress"]) == 2
    line = stderr_line(capsys.readouterr())
    assert "broken.yaml" in line
    assert "hard.alpha: must be > 0, got -1" in line


def test_check_of_an_invalid_preset_in_a_real_process(tmp_path: Path) -> None:
    bad = tmp_path / "broken.yaml"
    bad.write_text("schema_version: 1\ncontrol: {k_p: fast}\n")
    result = subprocess.run(
        [sys.executable, "-m", "isp_studio.cli", "check", str(bad)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 2
    assert result.stdout == ""
    assert result.stderr.count("\n") == 1
    assert "Traceback" not in result.stderr
    assert "broken.yaml: control.k_p: expected a number, got 'fast'" in result.stderr


def test_check_stops_before_replaying_anything_if_one_preset_is_invalid(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    good = Preset(name="good", regression=(entry(collisions=Expectation("==", 0)),))
    save_preset(good, tmp_path)
    (tmp_path / "bad.yaml").write_text("schema_version: 3\n")
    calls = []
    monkeypatch.setattr(check, "replay", lambda *args: calls.append(args))
    with pytest.raises(PresetError, match=r"bad\.yaml: schema_version: must be 1, got 3"):
        run_check([], presets_dir=tmp_path, progress=False, stream=io.StringIO())
    assert calls == []


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["run", "--scenario", "nope"], "unknown scenario 'nope'"),
        (["run", "--scenario", "head_on", "--seed", "-1"], "--seed"),
        (["run", "--scenario", "head_on", "--bogus"], "unrecognized arguments: --bogus"),
        (["run"], "--scenario"),
        (["frobnicate"], "invalid choice"),
        (["run", "--scenario", "head_on", "--preset", "no_such_preset"], "no preset named"),
        (["check", "not a preset"], "not a preset name"),
        (["diff", "default"], "the following arguments are required: B"),
        (["check", "--perturb", "-1"], "argument --perturb: must be >= 0"),
        (["check", "--perturb", "two"], "argument --perturb: expected an integer"),
        (["check", "--workers", "0"], "argument --workers: must be >= 1"),
    ],
)
def test_bad_input_exits_2_with_one_line(
    argv: list[str], expected: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(argv) == 2
    line = stderr_line(capsys.readouterr())
    assert line.startswith("isp-studio: ")
    assert expected in line


@pytest.fixture
def presets_in(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Make the CLI save presets into a temp folder, the user presets folder of this test."""
    folder = tmp_path / "presets"
    folder.mkdir()
    monkeypatch.setenv(presets.PRESETS_DIR_ENV, str(folder))
    return folder


def test_import_ros_writes_a_preset_that_loads(
    presets_in: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["import-ros", str(ROS_FIELD), str(ROS_CONTROLLER), "--name", "reference"]
    assert cli.main(argv) == 0
    out = capsys.readouterr().out.splitlines()
    assert out == [
        f"wrote {presets_in / 'reference.yaml'}",
        "not mapped: isp_controller_params.steering_gain",
    ]
    preset = load_preset("reference", presets_in)
    assert preset.params.control.inertia == 0.1
    assert preset.params.control.accel_shape.translation == -2.0

    assert cli.main(argv) == 2  # exists
    assert "reference.yaml: exists" in stderr_line(capsys.readouterr())
    assert cli.main([*argv, "--overwrite"]) == 0


def test_import_ros_with_a_broken_file_exits_2(
    presets_in: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    broken = tmp_path / "controller.yaml"
    broken.write_text("isp_controller_params:\n  K_P: [1,\n")
    argv = ["import-ros", str(ROS_FIELD), str(broken), "--name", "x"]
    assert cli.main(argv) == 2
    assert "controller.yaml: line" in stderr_line(capsys.readouterr())
    assert list(presets_in.iterdir()) == []


# ----------------------------------------------------------------------------------------------
# run_check with a stand-in replay (fast) and with the real one


def fake_replay(
    preset: Preset, regression_entry: RegressionEntry, perturbation=None
) -> EntryResult:
    """Pretends every run had one collision and a minimum TTC of 2.5 s (2.5 - |dx| mm when
    perturbed, and 0.5 s for a perturbed slalom)."""
    if regression_entry.scenario == "crowd":
        raise RuntimeError("the simulator fell over")
    ttc_s = 2.5 if perturbation is None else 2.5 - abs(perturbation.dx_m) * 1e3
    if perturbation is not None and regression_entry.scenario == "slalom":
        ttc_s = 0.5
    metrics = {"collisions": 1, "min_ttc_s": ttc_s}
    outcomes = tuple(
        Outcome(metric, expectation, metrics[metric], expectation.check(metrics[metric]))
        for metric, expectation in regression_entry.expect.items()
    )
    return EntryResult(preset.name, regression_entry, metrics, outcomes, perturbation=perturbation)


def test_run_check_prints_a_table_and_a_summary(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(check, "replay", fake_replay)
    ok = entry("head_on", 0, min_ttc_s=Expectation(">=", 1.0))
    failing = entry("slalom", 3, collisions=Expectation("==", 0), min_ttc_s=Expectation(">", 2))
    save_preset(Preset(name="first", regression=(ok,)), tmp_path)
    save_preset(Preset(name="second", regression=(failing, ok)), tmp_path)
    out = io.StringIO()
    assert run_check([], presets_dir=tmp_path, progress=False, stream=out) == 1
    lines = out.getvalue().splitlines()
    assert lines[0].split() == ["preset", "scenario", "seed", "agents", "status", "results"]
    assert lines[1].split() == ["first", "head_on", "0", "-", "PASS", "min_ttc_s", "2.5", "(>=1)"]
    assert "FAIL" in lines[2] and "collisions 1 (0) ✗" in lines[2]
    assert "min_ttc_s 2.5 (>2)" in lines[2]
    assert lines[3].split()[:5] == ["second", "head_on", "0", "-", "PASS"]
    assert lines[-1].startswith("2 passed, 1 failed in ")

    out = io.StringIO()
    assert run_check(["first"], presets_dir=tmp_path, progress=False, stream=out) == 0
    assert out.getvalue().splitlines()[-1].startswith("1 passed, 0 failed")


def test_run_check_reports_a_crash_as_a_failure_and_goes_on(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(check, "replay", fake_replay)
    regression = (
        entry("crowd", 1, collisions=Expectation("==", 1)),
        entry(collisions=Expectation("==", 1)),
    )
    save_preset(Preset(name="p", regression=regression), tmp_path)
    out = io.StringIO()
    assert run_check(["p"], presets_dir=tmp_path, progress=False, stream=out) == 1
    text = out.getvalue()
    assert re.search(r"^p +crowd +1 +- +ERROR +RuntimeError: the simulator fell over$", text, re.M)
    assert "1 passed, 1 failed" in text


def test_a_preset_without_a_regression_block_is_reported(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(check, "replay", fake_replay)
    save_preset(Preset(name="bare"), tmp_path)
    out = io.StringIO()
    assert run_check([], presets_dir=tmp_path, progress=False, stream=out) == 0
    assert "bare: no regression block" in out.getvalue()
    assert out.getvalue().splitlines()[-1].startswith("0 passed, 0 failed")


def test_run_check_with_nothing_to_check_is_bad_input(tmp_path: Path) -> None:
    with pytest.raises(PresetError, match="no preset files to check"):
        run_check([], presets_dir=tmp_path, progress=False, stream=io.StringIO())


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_goes_to_the_progress_stream_and_only_on_a_terminal(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(check, "replay", fake_replay)
    regression = (
        entry("head_on", 0, collisions=Expectation("==", 1)),
        entry("slalom", 2, collisions=Expectation("==", 1)),
    )
    save_preset(Preset(name="p", regression=regression), tmp_path)
    out, err = io.StringIO(), Terminal()
    assert run_check(["p"], presets_dir=tmp_path, stream=out, progress_stream=err) == 0
    assert "0/2 [" in err.getvalue()  # tqdm's bar, redrawn in place
    assert "[" not in out.getvalue().splitlines()[0]
    quiet = io.StringIO()  # not a terminal: no bar at all
    assert run_check(["p"], presets_dir=tmp_path, stream=io.StringIO(), progress_stream=quiet) == 0
    assert quiet.getvalue() == ""


def test_perturbed_replays_print_min_median_max_and_fail_if_one_fails(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls: list = []

    def recording(preset, regression_entry, perturbation=None):
        calls.append((regression_entry.scenario, perturbation))
        return fake_replay(preset, regression_entry, perturbation)

    monkeypatch.setattr(check, "replay", recording)
    regression = (
        entry("head_on", 0, collisions=Expectation("==", 1), min_ttc_s=Expectation(">=", 1.0)),
        entry("slalom", 1, min_ttc_s=Expectation(">=", 1.0)),
    )
    save_preset(Preset(name="p", regression=regression), tmp_path)
    out = io.StringIO()
    code = run_check(["p"], perturb=2, presets_dir=tmp_path, progress=False, stream=out)
    assert code == 1
    # 1 native + 2 perturbed replays per entry, the native one first, the draws per entry.
    assert [scenario for scenario, _ in calls] == ["head_on"] * 3 + ["slalom"] * 3
    assert [p is None for _, p in calls] == [True, False, False] * 2
    head_on = regression[0]
    assert calls[1][1] == check.perturbation_for(head_on, 1)
    assert calls[2][1] == check.perturbation_for(head_on, 2)
    lines = out.getvalue().splitlines()
    assert lines[0].startswith("Each entry: 1 native + 2 perturbed replays")
    assert lines[1].split() == [
        "preset",
        "scenario",
        "seed",
        "agents",
        "status",
        "replays",
        "passed",
    ]
    assert lines[2].split() == ["p", "head_on", "0", "-", "PASS", "3/3"]
    assert lines[3].split() == ["collisions", "(1)", "min", "1", "median", "1", "max", "1"]
    ttcs = sorted(2.5 - abs(p.dx_m) * 1e3 if p else 2.5 for _, p in calls[:3])
    expected = ["min_ttc_s", "(>=1)", "min", f"{ttcs[0]:.4g}", "median", f"{ttcs[1]:.4g}"]
    assert lines[4].split() == [*expected, "max", "2.5"]
    assert lines[5].split() == ["p", "slalom", "1", "-", "FAIL", "1/3"]
    assert lines[6].split() == [
        "min_ttc_s",
        "(>=1)",
        "min",
        "0.5",
        "median",
        "0.5",
        "max",
        "2.5",
        "✗",
        "2/3",
    ]
    assert lines[-1].startswith("1 passed, 1 failed in ")


def test_perturbed_replay_errors_are_listed(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(check, "replay", fake_replay)
    save_preset(
        Preset(name="p", regression=(entry("crowd", 1, collisions=Expectation("==", 1)),)), tmp_path
    )
    out = io.StringIO()
    assert run_check(["p"], perturb=1, presets_dir=tmp_path, progress=False, stream=out) == 1
    text = out.getvalue()
    assert re.search(r"^p +crowd +1 +- +ERROR +0/2$", text, re.M)
    assert "    replay 0: RuntimeError: the simulator fell over" in text
    assert "    replay 1: RuntimeError: the simulator fell over" in text
    assert "collisions  (1)  min n/a" in text


def test_run_check_refuses_bad_counts(tmp_path: Path) -> None:
    save_preset(Preset(name="p", regression=(entry(collisions=Expectation("==", 0)),)), tmp_path)
    with pytest.raises(ValueError, match="perturb must be >= 0"):
        run_check(["p"], perturb=-1, presets_dir=tmp_path, progress=False)
    with pytest.raises(ValueError, match="workers must be >= 1"):
        run_check(["p"], workers=0, presets_dir=tmp_path, progress=False)


TINY = """schema_version: 1
description: two 1 s runs, for the tests
regression:
- {scenario: open_road, seed: 0, duration_s: 1, expect: {collisions: 0, path_length_m: '>=1'}}
- {scenario: head_on, seed: 2, duration_s: 1, expect: {collisions: 0, reached_goal: false}}
"""


def test_check_with_one_perturbation_on_a_tiny_preset(tmp_path: Path) -> None:
    (tmp_path / "tiny.yaml").write_text(TINY)
    out = io.StringIO()
    code = run_check(["tiny"], perturb=1, presets_dir=tmp_path, progress=False, stream=out)
    assert code == 0, out.getvalue()
    lines = out.getvalue().splitlines()
    assert lines[2].split() == ["tiny", "open_road", "0", "-", "PASS", "2/2"]
    low, median, high = (float(x) for x in lines[4].split()[3:8:2])
    assert lines[4].split()[:2] == ["path_length_m", "(>=1)"]
    assert 1.0 <= low <= median <= high
    assert lines[-1].startswith("2 passed, 0 failed in ")
    # A bound between the native value and its neighbours' would fail: the values differ.
    native = replay(load_preset("tiny", tmp_path), load_preset("tiny", tmp_path).regression[0])
    item = load_preset("tiny", tmp_path).regression[0]
    perturbed = replay(Preset(name="tiny"), item, perturbation=check.perturbation_for(item, 1))
    assert perturbed.perturbation == check.perturbation_for(item, 1)
    assert perturbed.metrics["path_length_m"] != native.metrics["path_length_m"]
    assert perturbed.metrics["path_length_m"] == pytest.approx(
        native.metrics["path_length_m"], abs=2e-3
    )


@pytest.mark.slow
def test_check_in_worker_processes_gives_the_same_table(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "tiny.yaml").write_text(TINY)
    path = str(tmp_path / "tiny.yaml")
    assert cli.main(["check", path, "--perturb", "1", "--workers", "2"]) == 0
    parallel = capsys.readouterr().out.splitlines()
    assert cli.main(["check", path, "--perturb", "1", "--workers", "1"]) == 0
    serial = capsys.readouterr().out.splitlines()
    assert parallel[:-1] == serial[:-1]  # all but the time
    assert parallel[-1].startswith("2 passed, 0 failed in ")


def test_check_exits_1_when_an_expectation_fails(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    failing = TINY.replace("path_length_m: '>=1'", "path_length_m: '>=100'")
    (tmp_path / "tiny.yaml").write_text(failing)
    assert cli.main(["check", str(tmp_path / "tiny.yaml"), "--workers", "1"]) == 1
    out = capsys.readouterr().out
    assert "path_length_m" in out and "(>=100) ✗" in out
    assert out.splitlines()[-1].startswith("1 passed, 1 failed in ")


def test_a_real_short_replay(tmp_path: Path) -> None:
    short = RegressionEntry(
        "open_road",
        0,
        duration_s=1.0,
        expect=types.MappingProxyType(
            {
                "collisions": Expectation("==", 0),
                "sim_time_s": Expectation(">=", 0.99),
                "reached_goal": Expectation("==", True),  # not in 1 s: fails
            }
        ),
    )
    result = replay(Preset(name="quick"), short)
    assert result.metrics["scenario"] == "open_road"
    assert [outcome.passed for outcome in result.outcomes] == [True, True, False]
    assert not result.passed
    assert result.failures() == ["reached_goal false (true) ✗"]


# ----------------------------------------------------------------------------------------------
# The shipped presets


def shipped_files() -> list[Path]:
    return sorted(SHIPPED_PRESETS_DIR.glob("*.yaml"))


def regression_cases() -> list:
    """One pytest param per (shipped preset, regression entry), ids like default-head_on-0."""
    cases, seen = [], set()
    for path in shipped_files():
        try:
            preset = load_preset(str(path))
        except PresetError as err:  # reported by test_shipped_presets_load; keep collecting
            cases.append(
                pytest.param(None, None, id=f"{path.stem}-invalid", marks=pytest.mark.slow)
            )
            del err
            continue
        for item in preset.regression:
            case_id = f"{preset.name}-{item.scenario}-{item.seed}"
            if item.agents is not None:
                case_id += f"-a{item.agents}"
            while case_id in seen:
                case_id += "+"
            seen.add(case_id)
            cases.append(pytest.param(preset, item, id=case_id, marks=pytest.mark.slow))
    return cases


@pytest.mark.parametrize("path", shipped_files(), ids=lambda path: path.stem)
def test_shipped_presets_load(path: Path) -> None:
    preset = load_preset(str(path))
    assert preset.name == path.stem
    assert preset.description.strip()
    assert preset.regression, "a shipped preset needs a regression block"


def test_the_shipped_presets() -> None:
    names = list_presets()
    assert {"default", "cautious", "agile", "crowd"} <= set(names)
    assert load_preset("default").params == Params()
    covered = {item.scenario for name in names for item in load_preset(name).regression}
    assert covered == set(SCENARIOS)


@pytest.mark.parametrize("path", shipped_files(), ids=lambda path: path.stem)
def test_shipped_regressions_replay_seeds_the_tuning_never_used(path: Path) -> None:
    preset = load_preset(str(path))
    tuned_on = [item.label() for item in preset.regression if item.seed in TUNING_SEEDS]
    assert not tuned_on, f"entries on tuning seeds 0-99: {tuned_on}"
    # The description says which seeds tuned it.
    assert re.search(r"[Tt]uned .*seeds \d", preset.description.replace("\n", " "))


@pytest.mark.parametrize(("preset", "regression_entry"), regression_cases())
def test_shipped_preset_regression(preset: Preset | None, regression_entry) -> None:
    assert preset is not None, "the preset does not load (see test_shipped_presets_load)"
    result = replay(preset, regression_entry)
    assert result.passed, f"{preset.name} {regression_entry.label()}: " + "; ".join(
        result.failures()
    )
