"""The command line a user reads: help for every flag, choices, PRESET, --version, and flags
that mean nothing for the scenario refused (exit 2, one line)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

import isp_studio
from isp_studio import cli, sim2d
from isp_studio.isp.params import Params
from isp_studio.panels.sim_panel import AGENT_DEFAULTS
from isp_studio.preset import Preset, load_preset, save_preset
from isp_studio.report import format_value


def subcommands() -> dict[str, argparse.ArgumentParser]:
    parser = cli.build_parser()
    (sub,) = (a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def one_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err.strip()


def test_every_flag_and_argument_has_help() -> None:
    missing = [
        f"{name} {action.dest}"
        for name, parser in {"isp-studio": cli.build_parser(), **subcommands()}.items()
        for action in parser._actions
        if not isinstance(action, argparse._SubParsersAction)
        and (not action.help or action.help == argparse.SUPPRESS)
    ]
    assert missing == []


def test_scenarios_are_choices_and_preset_help_gives_the_lookup_order() -> None:
    commands = subcommands()
    for name in ("serve", "run"):
        (scenario,) = (a for a in commands[name]._actions if a.dest == "scenario")
        assert tuple(scenario.choices) == sim2d.SCENARIOS
    preset_args = [
        action
        for parser in commands.values()
        for action in parser._actions
        if action.dest in ("preset", "presets", "a", "b", "base")
    ]
    # serve, run, sweep, check, diff A and B, replay, tune BASE, compare A and B
    assert len(preset_args) == 10
    for action in preset_args:
        assert "user presets folder and then in the presets shipped" in action.help
        assert "path to a .yaml file" in action.help
    for parser in commands.values():
        assert "ISP_STUDIO_PRESETS_DIR" in parser.format_help()


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--version"])
    assert exit_info.value.code == 0
    assert capsys.readouterr().out == f"isp-studio {isp_studio.__version__}\n"


def test_the_scenarios_that_take_agents_are_those_whose_world_they_change() -> None:
    changed = {
        scenario
        for scenario in sim2d.SCENARIOS
        if sim2d.make_world(scenario, seed=0, params=Params(), agents=0).agent_count
        != sim2d.make_world(scenario, seed=0, params=Params()).agent_count
    }
    assert changed == set(sim2d.SCENARIOS_WITH_AGENTS) == set(AGENT_DEFAULTS)


@pytest.mark.parametrize(
    "argv",
    [
        ["run", "--scenario", "head_on", "--agents", "3"],
        ["serve", "--scenario", "slalom", "--agents", "0"],
        ["serve", "--agents", "10"],  # the default scenario, head_on
        ["sweep", "--scenarios", "head_on,follow", "--seeds", "0", "--agents", "5"],
    ],
    ids=["run", "serve", "serve-default", "sweep"],
)
def test_agents_for_a_scenario_without_an_agent_count_is_bad_input(
    argv: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(argv) == 2
    line = one_line(capsys)
    assert line.startswith("isp-studio: argument --agents: ")
    assert "only crossing and crowd take one" in line


@pytest.mark.parametrize(("scenario", "agents"), [("head_on", None), ("crowd", 4)])
def test_a_duration_beyond_the_time_limit_is_bad_input(
    scenario: str, agents: int | None, capsys: pytest.CaptureFixture[str]
) -> None:
    limit_s = sim2d.make_world(scenario, seed=0, params=Params(), agents=agents).time_limit_s
    argv = ["run", "--scenario", scenario, "--duration-s", f"{limit_s + 0.5}"]
    argv += [] if agents is None else ["--agents", str(agents)]
    assert cli.main(argv) == 2
    assert one_line(capsys) == (
        f"isp-studio: argument --duration-s: {scenario} ends at its time limit of {limit_s:g} s, "
        f"got {limit_s + 0.5:g}"
    )


def test_a_duration_within_the_limit_runs(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["run", "--scenario", "head_on", "--duration-s", "0.5", "--json"]) == 0
    metrics = json.loads(capsys.readouterr().out)
    assert metrics["frames"] == 15 and metrics["sim_time_s"] == pytest.approx(0.5)


def test_presets_dir_is_where_names_are_looked_up_first_and_saves_go(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    mine = tmp_path / "mine"
    sharp = Preset(name="default", params=Params().replace("hard.alpha", 40.0))
    save_preset(sharp, mine)
    argv = ["diff", "default", str(mine / "default.yaml"), "--presets-dir", str(mine)]
    assert cli.main(argv) == 0
    assert capsys.readouterr().out == "default and default have the same parameters\n"
    # "default" is the user's (alpha 40); "agile" is found among the shipped presets.
    assert cli.main(["diff", "agile", "default", "--presets-dir", str(mine)]) == 0
    agile_alpha = load_preset("agile").params.hard.alpha
    assert f"hard.alpha: {agile_alpha:g} → 40\n" in capsys.readouterr().out

    ros = Path(__file__).parent / "data" / "ros"
    field, controller = ros / "isp_field_params.yaml", ros / "controller_params.yaml"
    argv = ["import-ros", str(field), str(controller), "--name", "ros", "--presets-dir", str(mine)]
    assert cli.main(argv) == 0
    assert capsys.readouterr().out.startswith(f"wrote {mine / 'ros.yaml'}\n")
    assert sorted(p.name for p in mine.iterdir()) == ["default.yaml", "ros.yaml"]


@pytest.mark.parametrize(
    ("value", "digits", "text"),
    [
        (0.1 + 0.2, None, "0.30000000000000004"),  # exact: never two values alike
        (0.1 + 0.2, 4, "0.3"),
        (40.0, None, "40"),
        (1234567.0, 4, "1.235e+06"),
        (float("inf"), 4, "inf"),
        (float("-inf"), None, "-inf"),
        (float("nan"), 4, "nan"),
        (True, None, "true"),
        (False, 4, "false"),
        (None, 4, "n/a"),
        (7, 4, "7"),
        ("min", None, "min"),
    ],
)
def test_one_value_formatter(value: object, digits: int | None, text: str) -> None:
    assert format_value(value, digits=digits) == text
