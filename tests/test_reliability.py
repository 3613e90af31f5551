"""Bad input, faults and hostile clients: a clear error, nothing lost, nothing executed.

- CLI: every kind of bad input, through real `python -m isp_studio.cli` processes, exits 2 with
  one line on stderr naming the problem, and never a traceback.
- Faults: a process that is SIGKILLed (for real, in a loop) while it saves presets never leaves
  a corrupt, partial or empty preset, never loses the previous version, and does not leave a
  growing heap of temp files behind.
- Security: preset names cannot leave presets/; object-constructing YAML tags are refused
  without running; oversized input is refused before it is parsed; the studio binds 127.0.0.1
  by default and warns otherwise; a hostile websocket client (speaking viser's protocol
  directly, so nothing in the browser UI can stop it) cannot read files outside presets/, write
  outside presets/, push out-of-bounds or NaN values, or upload an oversized or hostile file.
- Studio: an exception inside a tick is logged with its traceback, shown, and the studio keeps
  serving and can reset.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import json
import logging
import os
import random
import re
import signal
import socket
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
import urllib.request
import uuid
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import msgspec
import pytest
import viser
from viser import _messages as viser_messages
from waiting import wait_until

from isp_studio import cli, server, viser_fixes
from isp_studio.isp.params import Params, declarations
from isp_studio.panels import Reset, Step
from isp_studio.preset import (
    MAX_PRESET_BYTES,
    SHIPPED_PRESETS_DIR,
    Preset,
    PresetError,
    list_presets,
    load_preset,
    preset_from_text,
    save_preset,
)
from isp_studio.server import Studio, quiet_websockets

ROS_DIR = Path(__file__).parent / "data" / "ros"


# ----------------------------------------------------------------------------------------------
# CLI: the bad-input matrix


def _shell_payload(marker: Path) -> str:
    return json.dumps([f"touch {marker}"])


def _files(folder: Path) -> dict[str, Path]:
    """Preset files with every kind of problem, written into `folder`."""
    marker = folder / "MARKER"
    texts: dict[str, str | bytes] = {
        "invalid_value.yaml": "schema_version: 1\nhard: {alpha: -1}\n",
        "unknown_key.yaml": "schema_version: 1\nhard: {alhpa: 1}\n",
        "nan.yaml": "schema_version: 1\ncontrol: {k_p: .nan}\n",
        "malformed.yaml": "schema_version: 1\nhard: {alpha: [\n",
        "empty.yaml": "",
        "binary.yaml": bytes(range(256)),
        "too_big.yaml": "#" * (MAX_PRESET_BYTES + 1),
        "python_tag.yaml": f"!!python/object/apply:os.system {_shell_payload(marker)}\n",
        "python_tag_in_section.yaml": (
            f"schema_version: 1\nhard: !!python/object/apply:os.system {_shell_payload(marker)}\n"
        ),
        "bad_float_tag.yaml": "schema_version: 1\nhard: {alpha: !!float x}\n",
        "bad_bool_tag.yaml": "schema_version: 1\nname: !!bool 0\n",
        "schema_2.yaml": "schema_version: 2\n",
        "no_schema.yaml": "hard: {alpha: 3}\n",
        "list.yaml": "- schema_version: 1\n",
        "alias.yaml": "a: &x [1]\nb: *x\n",
        "bad_scenario.yaml": (
            "schema_version: 1\nregression:\n"
            "  - {scenario: nowhere, seed: 0, expect: {collisions: 0}}\n"
        ),
        "good_a.yaml": "schema_version: 1\n",
        "good_b.yaml": "schema_version: 1\nhard: {alpha: 30.0}\n",
        "notes.txt": "schema_version: 1\n",
    }
    paths = {}
    for name, text in texts.items():
        path = folder / name
        path.write_bytes(text.encode("utf-8") if isinstance(text, str) else text)
        paths[name] = path
    (folder / "dir.yaml").mkdir()
    paths["dir.yaml"] = folder / "dir.yaml"
    paths["MARKER"] = marker
    return paths


def _cases(f: dict[str, Path]) -> dict[str, tuple[list[str], str]]:
    """case id → (argv, what the one stderr line must contain)."""
    run = ["run", "--scenario", "head_on"]
    return {
        "no-command": ([], "required: command"),
        "unknown-command": (["frobnicate"], "invalid choice: 'frobnicate'"),
        "unknown-flag": ([*run, "--bogus"], "unrecognized arguments: --bogus"),
        "run-without-scenario": (["run"], "--scenario"),
        "unknown-scenario": (["run", "--scenario", "nowhere"], "unknown scenario 'nowhere'"),
        "negative-seed": ([*run, "--seed", "-1"], "--seed: must be >= 0"),
        "text-seed": ([*run, "--seed", "abc"], "--seed: expected an integer"),
        "nan-duration": ([*run, "--duration-s", "nan"], "--duration-s: must be a finite"),
        "inf-duration": ([*run, "--duration-s", "inf"], "--duration-s: must be a finite"),
        "zero-duration": ([*run, "--duration-s", "0"], "--duration-s: must be a finite"),
        "too-many-agents": (["run", "--scenario", "crowd", "--agents", "100000"], "agents"),
        "unknown-preset-name": ([*run, "--preset", "nope"], "no preset named 'nope'"),
        "missing-preset-file": (
            [*run, "--preset", str(f["good_a.yaml"].parent / "gone.yaml")],
            "no such file",
        ),
        "preset-is-a-directory": ([*run, "--preset", str(f["dir.yaml"])], "no such file"),
        "preset-not-yaml": ([*run, "--preset", str(f["notes.txt"])], "not a preset name"),
        "invalid-value": (
            [*run, "--preset", str(f["invalid_value.yaml"])],
            "hard.alpha: must be > 0, got -1",
        ),
        "unknown-key": ([*run, "--preset", str(f["unknown_key.yaml"])], "hard.alhpa: unknown key"),
        "nan-value": ([*run, "--preset", str(f["nan.yaml"])], "control.k_p: must be finite"),
        "malformed-yaml": ([*run, "--preset", str(f["malformed.yaml"])], "malformed YAML"),
        "empty-file": ([*run, "--preset", str(f["empty.yaml"])], "empty"),
        "binary-file": ([*run, "--preset", str(f["binary.yaml"])], "not valid UTF-8"),
        "oversized-file": ([*run, "--preset", str(f["too_big.yaml"])], "size limit"),
        "python-tag": ([*run, "--preset", str(f["python_tag.yaml"])], "YAML tag not allowed"),
        "python-tag-in-section": (
            [*run, "--preset", str(f["python_tag_in_section.yaml"])],
            "YAML tag not allowed",
        ),
        "bad-float-tag": ([*run, "--preset", str(f["bad_float_tag.yaml"])], "bad_float_tag.yaml"),
        "bad-bool-tag": ([*run, "--preset", str(f["bad_bool_tag.yaml"])], "bad_bool_tag.yaml"),
        "schema-2": ([*run, "--preset", str(f["schema_2.yaml"])], "schema_version: must be 1"),
        "no-schema": ([*run, "--preset", str(f["no_schema.yaml"])], "schema_version: required"),
        "top-level-list": ([*run, "--preset", str(f["list.yaml"])], "mapping at the top level"),
        "alias": ([*run, "--preset", str(f["alias.yaml"])], "aliases are not allowed"),
        "unknown-regression-scenario": (
            [*run, "--preset", str(f["bad_scenario.yaml"])],
            "regression[0].scenario",
        ),
        "serve-port-out-of-range": (["serve", "--port", "70000"], "--port: must be <= 65535"),
        "serve-unknown-scenario": (
            ["serve", "--scenario", "nowhere", "--port", "0"],
            "unknown scenario 'nowhere'",
        ),
        "serve-invalid-preset": (
            ["serve", "--preset", str(f["invalid_value.yaml"]), "--port", "0"],
            "hard.alpha",
        ),
        "check-unknown-preset": (["check", "nope"], "no preset named 'nope'"),
        "check-invalid-preset": (["check", str(f["invalid_value.yaml"])], "hard.alpha"),
        "diff-unknown-preset": (["diff", str(f["good_a.yaml"]), "nope"], "nope"),
        "import-ros-missing-files": (
            [
                "import-ros",
                str(f["good_a.yaml"].parent / "x.yaml"),
                str(f["good_a.yaml"].parent / "y.yaml"),
                "--name",
                "x",
            ],
            "cannot read",
        ),
        "import-ros-escaping-name": (
            [
                "import-ros",
                str(ROS_DIR / "isp_field_params.yaml"),
                str(ROS_DIR / "controller_params.yaml"),
                "--name",
                "../escape",
            ],
            "name: must match",
        ),
    }


def _run_cli(argv: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "isp_studio.cli", *argv],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "PYTHONWARNINGS": "error"},
    )


@pytest.fixture(scope="module")
def cli_results(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """Every case of the matrix, run in parallel processes (each one costs ~0.4 s)."""
    folder = tmp_path_factory.mktemp("cli")
    files = _files(folder)
    presets_before = sorted(os.listdir(SHIPPED_PRESETS_DIR))
    cases = _cases(files)
    with concurrent.futures.ThreadPoolExecutor(max_workers=4) as pool:
        futures = {case: pool.submit(_run_cli, argv, folder) for case, (argv, _) in cases.items()}
        results = {case: future.result() for case, future in futures.items()}
    presets_after = sorted(os.listdir(SHIPPED_PRESETS_DIR))
    return {
        "results": results,
        "cases": cases,
        "files": files,
        "presets": (presets_before, presets_after),
        "folder": folder,
    }


_CASE_IDS = list(_cases({name: Path("/x") / name for name in (
    "invalid_value.yaml", "unknown_key.yaml", "nan.yaml", "malformed.yaml", "empty.yaml",
    "binary.yaml", "too_big.yaml", "python_tag.yaml", "python_tag_in_section.yaml",
    "bad_float_tag.yaml", "bad_bool_tag.yaml", "schema_2.yaml", "no_schema.yaml", "list.yaml",
    "alias.yaml", "bad_scenario.yaml", "good_a.yaml", "good_b.yaml", "notes.txt", "dir.yaml",
)}))  # fmt: skip


@pytest.mark.parametrize("case", _CASE_IDS)
def test_bad_cli_input_exits_2_with_one_line_naming_the_problem(
    cli_results: dict[str, Any], case: str
) -> None:
    result = cli_results["results"][case]
    argv, expected = cli_results["cases"][case]
    assert "Traceback" not in result.stderr, f"{argv}: a traceback:\n{result.stderr}"
    assert result.returncode == 2, (argv, result.returncode, result.stderr)
    lines = result.stderr.splitlines()
    assert len(lines) == 1, f"{argv}: expected one line, got {lines}"
    assert lines[0].startswith("isp-studio: "), lines[0]
    assert expected in lines[0], (expected, lines[0])
    assert result.stdout == ""


def test_no_cli_input_ran_a_command_or_wrote_into_presets(cli_results: dict[str, Any]) -> None:
    assert not cli_results["files"]["MARKER"].exists()
    before, after = cli_results["presets"]
    assert before == after
    assert sorted(p.name for p in cli_results["folder"].iterdir() if p.name != "MARKER") == sorted(
        name for name in cli_results["files"] if name != "MARKER"
    )


def test_the_cli_reads_a_preset_outside_presets_it_is_the_users_own_file(
    cli_results: dict[str, Any],
) -> None:
    files = cli_results["files"]
    result = _run_cli(
        ["diff", str(files["good_a.yaml"]), str(files["good_b.yaml"])], cli_results["folder"]
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "hard.alpha: 25 → 30"


# ----------------------------------------------------------------------------------------------
# Faults: SIGKILL while saving

_SAVE_LOOP = textwrap.dedent(
    """
    import sys
    from pathlib import Path
    from isp_studio.isp.params import Params
    from isp_studio.preset import Preset, save_preset

    folder, started = Path(sys.argv[1]), Path(sys.argv[2])
    versions = [
        Preset(name="victim", description=f"version {i} " + "x" * (20_000 * i),
               params=Params().replace("control.k_p", float(i + 1)))
        for i in range(4)
    ]
    i = 1
    while True:
        save_preset(versions[i % 4], folder, overwrite=True)
        i += 1
        if i == 3:
            started.touch()
    """
)

#: The versions the loop writes, as (k_p, description).
_VERSIONS = {(float(i + 1), f"version {i} " + "x" * (20_000 * i)) for i in range(4)}

#: Kill rounds; half of them kill the moment a temp file appears (mid-save, by construction).
KILL_ROUNDS = 10


def _temp_files(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp"))


def test_sigkill_in_a_loop_while_saving_never_corrupts_loses_or_piles_up(tmp_path: Path) -> None:
    script = tmp_path / "save_loop.py"
    script.write_text(_SAVE_LOOP)
    folder = tmp_path / "presets"
    folder.mkdir()
    started = tmp_path / "started"
    save_preset(
        Preset(
            name="victim", description="version 0 ", params=Params().replace("control.k_p", 1.0)
        ),
        folder,
    )
    rng = random.Random(0)
    mid_save_kills = 0
    for round_index in range(KILL_ROUNDS):
        started.unlink(missing_ok=True)
        known_temps = set(_temp_files(folder))
        child = subprocess.Popen([sys.executable, str(script), str(folder), str(started)])
        try:
            deadline = time.monotonic() + 30
            while not started.exists():
                assert child.poll() is None, "the save loop died"
                assert time.monotonic() < deadline, "the save loop never started"
                time.sleep(0.005)
            if round_index % 2:
                # Kill the moment a new temp file exists: the save is between mkstemp and
                # os.replace (writing or fsyncing).
                deadline = time.monotonic() + 5
                while time.monotonic() < deadline:
                    if set(_temp_files(folder)) - known_temps:
                        mid_save_kills += 1
                        break
            else:
                # Read while the writer runs: every read sees one whole version.
                stop = time.monotonic() + rng.uniform(0.0, 0.25)
                while time.monotonic() < stop:
                    preset = load_preset("victim", folder)
                    assert (preset.params.control.k_p, preset.description) in _VERSIONS
        finally:
            child.send_signal(signal.SIGKILL)
            child.wait()
        assert child.returncode == -signal.SIGKILL
        preset = load_preset("victim", folder)  # parses: not partial, not empty
        assert (preset.params.control.k_p, preset.description) in _VERSIONS
        assert list_presets(folder) == ["victim"]
        temps = _temp_files(folder)
        assert len(temps) <= 1, (
            f"after {round_index + 1} SIGKILLs ({mid_save_kills} mid-save) {len(temps)} temp "
            f"files of killed saves are left in the presets folder: {temps}; a save should "
            "remove the temp files of earlier killed saves of the same preset"
        )
        assert sorted(p.name for p in folder.iterdir()) == sorted(["victim.yaml", *temps])


def test_a_save_clears_dead_processes_temp_files_but_not_a_live_ones(tmp_path: Path) -> None:
    # Two processes may save one preset at once (the studio, `import-ros --overwrite`): a save
    # must not delete the other's temp file while it is being written.
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    alive = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        dead_temp = tmp_path / f".mine.{dead.pid}.abc123.tmp"
        live_temp = tmp_path / f".mine.{alive.pid}.def456.tmp"
        own_temp = tmp_path / f".mine.{os.getpid()}.ghi789.tmp"  # no save of ours is running
        old_format = tmp_path / ".mine.xyz.tmp"
        other_preset = tmp_path / f".other.{dead.pid}.abc123.tmp"
        for path in (dead_temp, live_temp, own_temp, old_format, other_preset):
            path.write_text("partial")
        save_preset(Preset(name="mine"), tmp_path)
        assert _temp_files(tmp_path) == sorted([live_temp.name, other_preset.name])
    finally:
        alive.kill()
        alive.wait()


# ----------------------------------------------------------------------------------------------
# Security: names, tags, sizes


ESCAPING_NAMES = ["../escape", "..", ".", "a/b", "/abs", "a\x00b", "x.yaml", ".hidden", "~", ""]


@pytest.mark.parametrize("name", ESCAPING_NAMES, ids=repr)
def test_a_preset_name_cannot_write_outside_presets(tmp_path: Path, name: str) -> None:
    folder = tmp_path / "presets"
    folder.mkdir()
    for candidate in (name, str(tmp_path / "abs")):
        with pytest.raises(PresetError, match="name: must match"):
            save_preset(Preset(name=candidate), folder)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["presets"]
    assert list(folder.iterdir()) == []


def test_a_name_written_in_the_file_cannot_escape_either(tmp_path: Path) -> None:
    with pytest.raises(PresetError, match=r"name: must match"):
        preset_from_text("schema_version: 1\nname: ../../escape\n", "up.yaml")
    outside = tmp_path / "outside"
    outside.mkdir()
    source = outside / "mine.yaml"
    source.write_text("schema_version: 1\nhard: {alpha: 30.0}\n")
    folder = tmp_path / "presets"
    folder.mkdir()
    # A preset read from anywhere is saved under its name in the presets folder, nowhere else.
    path = save_preset(load_preset(str(source), folder), folder)
    assert path == folder / "mine.yaml"
    assert sorted(p.name for p in outside.iterdir()) == ["mine.yaml"]


@pytest.mark.parametrize(
    "tagged",
    [
        "!!python/object/apply:os.system {payload}",
        "!!python/object/apply:subprocess.check_call [{payload}]",
        "!!python/object/new:os.system {payload}",
        "!!python/name:os.system",
        "!!python/module:os",
        "!<tag:yaml.org,2002:python/object/apply:os.system> {payload}",
    ],
    ids=["apply", "apply-subprocess", "new", "name", "module", "verbatim"],
)
def test_object_constructing_yaml_tags_are_refused_and_nothing_runs(
    tmp_path: Path, tagged: str
) -> None:
    marker = tmp_path / "MARKER"
    text = "schema_version: 1\nhard: " + tagged.format(payload=_shell_payload(marker)) + "\n"
    path = tmp_path / "evil.yaml"
    path.write_text(text)
    with pytest.raises(PresetError, match="YAML tag not allowed"):
        load_preset(str(path))
    with pytest.raises(PresetError, match="YAML tag not allowed"):
        preset_from_text(text)
    assert not marker.exists()


def test_oversized_input_is_refused_before_it_is_read_whole(tmp_path: Path) -> None:
    with pytest.raises(PresetError, match="size limit"):
        preset_from_text(b"#" * (MAX_PRESET_BYTES + 1))
    preset_from_text(b"schema_version: 1\n" + b"#" * (MAX_PRESET_BYTES - 100))  # under: fine
    huge = tmp_path / "huge.yaml"
    with open(huge, "wb") as file:
        file.truncate(8 * 2**30)  # 8 GiB, sparse: only a bounded read can refuse it quickly
    start = time.monotonic()
    with pytest.raises(PresetError, match="size limit"):
        load_preset(str(huge))
    assert time.monotonic() - start < 2.0


def test_aliases_are_refused_so_a_small_file_cannot_expand() -> None:
    laughs = "schema_version: 1\na: &a [x, x, x, x, x, x, x, x, x]\n" + "".join(
        f"{chr(98 + i)}: &{chr(98 + i)} [{', '.join(['*' + chr(97 + i)] * 9)}]\n" for i in range(8)
    )
    with pytest.raises(PresetError, match="aliases are not allowed"):
        preset_from_text(laughs)


def test_no_preset_value_is_a_path_or_code() -> None:
    """Every string a preset holds is a closed choice or a checked name, or only shown."""
    for leaf in declarations():
        if leaf.kind is str:
            assert leaf.spec.choices, f"{leaf.path} is free text: it could carry a path"
    schema = json.dumps(__import__("isp_studio.preset").preset.preset_json_schema())
    assert "[A-Za-z0-9_-]{1,64}" in schema  # the name's pattern is part of the schema


# ----------------------------------------------------------------------------------------------
# Security: the bind address


def _listening(pid: int) -> list[tuple[str, int]]:
    """(address, port) of every TCP socket process `pid` listens on (from /proc)."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            link = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if link.startswith("socket:["):
            inodes.add(link[len("socket:[") : -1])
    found = []
    for table, family in (("tcp", socket.AF_INET), ("tcp6", socket.AF_INET6)):
        for line in Path(f"/proc/{pid}/net/{table}").read_text().splitlines()[1:]:
            fields = line.split()
            local, state, inode = fields[1], fields[3], fields[9]
            if state != "0A" or inode not in inodes:  # 0A: LISTEN
                continue
            address_hex, port_hex = local.split(":")
            raw = bytes.fromhex(address_hex)
            # /proc stores each 32-bit word of the address in host (little-endian) order.
            raw = b"".join(raw[i : i + 4][::-1] for i in range(0, len(raw), 4))
            found.append((socket.inet_ntop(family, raw), int(port_hex, 16)))
    return found


def _serve(preset: Path, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "isp_studio.cli",
            "serve",
            "--preset",
            str(preset),
            "--port",
            "0",
            *extra,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )


def _wait_serving(process: subprocess.Popen[str]) -> int:
    assert process.stdout is not None
    deadline = time.monotonic() + 40
    while time.monotonic() < deadline:
        line = process.stdout.readline()
        if match := re.search(r"serving on http://[^:]+:(\d+)", line):
            return int(match.group(1))
        if not line and process.poll() is not None:
            break
    raise AssertionError("the studio did not start")


def test_the_studio_binds_127_0_0_1_by_default_and_warns_when_bound_elsewhere(
    tmp_path: Path,
) -> None:
    assert cli.build_parser().parse_args(["serve"]).host == "127.0.0.1"
    import inspect

    assert inspect.signature(server.serve).parameters["host"].default == "127.0.0.1"
    preset = tmp_path / "p.yaml"
    preset.write_text("schema_version: 1\n")
    default, anywhere = _serve(preset), _serve(preset, "--host", "0.0.0.0")
    try:
        port = _wait_serving(default)
        assert _listening(default.pid) == [("127.0.0.1", port)]
        other_port = _wait_serving(anywhere)
        assert _listening(anywhere.pid) == [("0.0.0.0", other_port)]
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10) as response:
            assert response.status == 200
    finally:
        for process in (default, anywhere):
            process.send_signal(signal.SIGTERM)
        codes = [process.wait(timeout=20) for process in (default, anywhere)]
        errors = [
            process.stderr.read() if process.stderr else "" for process in (default, anywhere)
        ]
        for process in (default, anywhere):
            for stream in (process.stdout, process.stderr):
                if stream is not None:
                    stream.close()
    assert codes == [0, 0]
    assert "warning" not in errors[0]
    assert "warning: binding 0.0.0.0" in errors[1]
    assert "Traceback" not in errors[0] + errors[1]


# ----------------------------------------------------------------------------------------------
# The studio: hostile clients and failing ticks


@pytest.fixture
def studio(tmp_path: Path) -> Iterator[Studio]:
    quiet_websockets()
    folder = tmp_path / "presets"
    folder.mkdir()
    save_preset(Preset(name="default"), folder)
    before = set(threading.enumerate())
    viser_server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    built = Studio(
        viser_server, preset=load_preset("default", folder), presets_dir=folder, playing=False
    )
    built.start()
    try:
        yield built
    finally:
        built.stop()
        viser_server.stop()
    wait_until(lambda: set(threading.enumerate()) <= before, timeout_s=10.0)


class HostileClient:
    """A websocket client that speaks viser's protocol directly, bypassing the browser UI."""

    def __init__(self, port: int) -> None:
        self._port = port
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, daemon=True)
        self._thread.start()
        self._ws: Any = None
        #: The last value the server sent this client for each control (uuid → value).
        self.values: dict[str, Any] = {}
        self._call(self._connect())

    def _call(self, coroutine: Any) -> Any:
        return asyncio.run_coroutine_threadsafe(coroutine, self._loop).result(timeout=30)

    async def _connect(self) -> None:
        import websockets

        self._ws = await websockets.connect(
            f"ws://127.0.0.1:{self._port}",
            subprotocols=[f"viser-v{viser.__version__}"],
            max_size=None,
        )
        self._drain = asyncio.ensure_future(self._drain_forever())
        # A client counts as connected (its callbacks run) after its first camera message.
        await self._send(
            viser_messages.ViewerCameraMessage(
                wxyz=(1.0, 0.0, 0.0, 0.0),
                position=(0.0, 0.0, 1.0),
                fov=1.0,
                near=0.01,
                far=100.0,
                image_height=100,
                image_width=100,
                look_at=(0.0, 0.0, 0.0),
                up_direction=(0.0, 0.0, 1.0),
            )
        )

    async def _drain_forever(self) -> None:
        try:
            while True:
                self._record(await self._ws.recv())
        except Exception:  # closed
            return

    def _record(self, data: bytes) -> None:
        # viser's window: [8 B msgpack size][8 B compressed size][zstd msgpack][binary buffers].
        import zstandard

        compressed = int.from_bytes(data[8:16], "little")
        inner = zstandard.ZstdDecompressor().decompress(
            data[16 : 16 + compressed], max_output_size=int.from_bytes(data[:8], "little")
        )
        for message in msgspec.msgpack.decode(inner)["messages"]:
            if message.get("type") == "GuiUpdateMessage" and "value" in message["updates"]:
                self.values[message["uuid"]] = message["updates"]["value"]

    async def _send(self, message: Any) -> None:
        await self._ws.send(msgspec.msgpack.encode(message.as_serializable_dict()))

    def set(self, handle: Any, value: Any) -> None:
        """Send a new value for a GUI input, as a browser would (but any value at all)."""
        self._call(self._send(viser_messages.GuiUpdateMessage(handle._impl.uuid, {"value": value})))

    def click(self, button: Any) -> None:
        self.set(button, True)

    def upload(
        self,
        button: Any,
        filename: str,
        content: bytes,
        part_bytes: int = 65536,
        *,
        declared_bytes: int | None = None,
        part_count: int | None = None,
    ) -> None:
        """Upload `content` in parts; `declared_bytes` is the size announced (default: true);
        `part_count` sends that many parts of `content` each instead."""
        transfer = str(uuid.uuid4())
        parts = [content[i : i + part_bytes] for i in range(0, len(content), part_bytes)]
        if part_count is not None:
            parts = [content] * part_count
        declared = len(content) if declared_bytes is None else declared_bytes

        async def send() -> None:
            await self._send(
                viser_messages.FileTransferStartUpload(
                    button._impl.uuid,
                    transfer,
                    filename,
                    "application/x-yaml",
                    len(parts),
                    declared,
                )
            )
            for index, part in enumerate(parts):
                await self._send(
                    viser_messages.FileTransferPart(button._impl.uuid, transfer, index, part)
                )

        self._call(send())

    def close(self) -> None:
        async def close() -> None:
            await self._ws.close()
            self._drain.cancel()

        self._call(close())
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(5)
        self._loop.close()


def test_crossed_updates_from_two_clients_end_with_both_on_the_servers_value(
    studio: Studio,
) -> None:
    # viser echoes a client's update to every client but the sender: two updates crossing in
    # flight leave one client showing the other's value. The studio re-sends a control to
    # everyone once it is quiet (viser_fixes.EchoReconciler).
    alpha = studio.params_panel.controls["hard.alpha"]
    uuid_ = alpha._impl.uuid
    first, second = HostileClient(studio.server.get_port()), HostileClient(studio.server.get_port())
    try:
        wait_until(lambda: len(studio.server.get_clients()) == 2)
        sent_before = studio.echoes.sent
        for value in (31.0, 32.0, 33.0):
            first.set(alpha, value)
            second.set(alpha, value + 10.0)
        wait_until(lambda: studio.echoes.sent > sent_before and studio.echoes.pending == 0)
        final = studio.params.get().hard.alpha
        assert final in (33.0, 43.0) and alpha.value == final
        wait_until(lambda: first.values.get(uuid_) == final and second.values.get(uuid_) == final)
    finally:
        first.close()
        second.close()


def test_every_control_is_re_sent_to_every_client_once_they_are_idle_after_a_move(
    studio: Studio, hostile: HostileClient
) -> None:
    # The browser's one throttle for all controls can drop a page's update to one control
    # when it moves another within 50 ms: the page shows a value the server never got. Once
    # the clients are idle after a move, the sweep re-sends every control, so such a page
    # falls back to the value in effect; with nobody moving anything, nothing is re-sent.
    controls = studio.params_panel.controls
    sweeps = studio.echoes.sweeps
    time.sleep(2.5 * viser_fixes.IDLE_S)
    assert studio.echoes.sweeps == sweeps
    hostile.set(controls["hard.alpha"], 31.0)
    wait_until(lambda: studio.params.get().hard.alpha == 31.0)
    hostile.values.clear()  # from now on: what the server sends after the move
    wanted = {
        controls[path]._impl.uuid: controls[path].value
        for path in ("hard.alpha", "soft.beta", "camera.hfov_deg")
    }
    wait_until(
        lambda: all(hostile.values.get(uuid) == value for uuid, value in wanted.items()),
        timeout_s=10 * viser_fixes.IDLE_S,
    )
    assert studio.echoes.sweeps == sweeps + 1


def test_viser_fixes_apply_to_this_viser(studio: Studio) -> None:
    applied = viser_fixes.Applied(loop_safe_events=True, upload_limit=True)
    assert studio.fixes == applied
    assert viser_fixes.applied_on(studio.server) == applied


def test_a_loop_safe_event_set_from_another_thread_wakes_waiters_on_the_loop_only() -> None:
    loop = asyncio.new_event_loop()
    try:
        event = viser_fixes.LoopSafeEvent(loop)
        waiter = loop.create_task(event.wait())
        loop.run_until_complete(asyncio.sleep(0))  # the waiter is parked on the event
        setter = threading.Thread(target=event.set)
        setter.start()
        setter.join()
        # asyncio.Event.set() would have completed the waiter's future here, from the setter
        # thread, while the loop may be touching the same deque.
        assert not event.is_set() and not waiter.done()
        loop.run_until_complete(asyncio.wait_for(waiter, timeout=5))
        assert event.is_set() and waiter.result() is True
        event.clear()
        loop.run_until_complete(_set_on_loop(event))  # on its loop it is a plain set()
        assert event.is_set()
    finally:
        loop.close()
    event.set()  # a closed loop: nothing to wake, no error


def test_a_loop_safe_event_hands_one_set_over_to_its_loop_at_a_time() -> None:
    """viser sets the event for every message queued: off the loop, a set while an earlier one
    is on its way must not write to the loop's wake-up pipe again. One while the event is set
    must: another waiter may clear it before the next one waits (every client's sender waits
    on the broadcast buffer's event)."""
    loop = asyncio.new_event_loop()
    try:
        event = viser_fixes.LoopSafeEvent(loop)
        handed: list[object] = []
        hand_over = loop.call_soon_threadsafe

        def counted(callback: Any, *args: Any) -> Any:
            handed.append(callback)
            return hand_over(callback, *args)

        loop.call_soon_threadsafe = counted  # type: ignore[method-assign]
        waiter = loop.create_task(event.wait())
        loop.run_until_complete(asyncio.sleep(0))

        def set_many() -> None:
            for _ in range(100):
                event.set()

        def from_a_thread() -> None:
            setter = threading.Thread(target=set_many)
            setter.start()
            setter.join()

        from_a_thread()
        assert len(handed) == 1 and not event.is_set()  # one on its way, not set yet
        loop.run_until_complete(asyncio.wait_for(waiter, timeout=5))
        assert event.is_set()
        from_a_thread()
        assert len(handed) == 2  # set, and still handed over once
        event.clear()  # one waiter woke and cleared it; the set on its way wakes the others
        second = loop.create_task(event.wait())
        loop.run_until_complete(asyncio.wait_for(second, timeout=5))
        assert event.is_set() and len(handed) == 2
    finally:
        loop.close()


def test_the_memory_trimmer_trims_once_a_period() -> None:
    trimmer = server.MemoryTrimmer(period_s=0.2)
    trimmer()
    assert trimmer.trims == 0  # not before the first period is over
    time.sleep(0.25)
    trimmer()
    trimmer()
    assert trimmer.trims == 1


async def _set_on_loop(event: asyncio.Event) -> None:
    event.set()


@pytest.fixture
def hostile(studio: Studio) -> Iterator[HostileClient]:
    client = HostileClient(studio.server.get_port())
    wait_until(lambda: studio.server.get_clients())
    try:
        yield client
    finally:
        client.close()  # before the server stops (a connected client makes stop() slow)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -5.0, 0.0, 1e9])
def test_a_hostile_out_of_bounds_or_nan_value_is_refused(
    studio: Studio, hostile: HostileClient, bad: float
) -> None:
    alpha = studio.params_panel.controls["hard.alpha"]
    before = studio.params.get()
    hostile.set(alpha, bad)
    wait_until(lambda: f"got {bad!r}" in (studio.params_panel.error_text or ""))
    wait_until(lambda: alpha.value == 25.0)
    assert studio.params.get() is before
    hostile.set(alpha, 30.0)  # and a good value after it still works
    wait_until(lambda: studio.params.get().hard.alpha == 30.0)


@pytest.mark.parametrize("name", ["../escape", "/tmp/escape", "a/b", "..", ""])
def test_a_hostile_save_name_writes_nothing_outside_presets(
    studio: Studio, hostile: HostileClient, name: str
) -> None:
    folder = studio.presets_panel._presets_dir
    outside_before = sorted(os.listdir(folder.parent))
    controls = studio.presets_panel.controls
    hostile.set(controls["name"], name)
    wait_until(lambda: controls["name"].value == name)
    hostile.click(controls["save"])
    wait_until(lambda: "⚠" in studio.presets_panel.status_text)
    assert "name" in studio.presets_panel.status_text
    assert sorted(os.listdir(folder)) == ["default.yaml"]
    assert sorted(os.listdir(folder.parent)) == outside_before
    assert not Path("/tmp/escape.yaml").exists()


def test_a_hostile_dropdown_value_cannot_load_a_file_outside_presets(
    studio: Studio, hostile: HostileClient, tmp_path: Path
) -> None:
    outside = tmp_path / "outside.yaml"
    outside.write_text("schema_version: 1\nhard: {alpha: 77.0}\n")
    controls = studio.presets_panel.controls
    before = studio.params.get()
    for ref in (str(outside), "../outside.yaml"):
        hostile.set(controls["choice"], ref)
        wait_until(lambda ref=ref: controls["choice"].value == ref)
        hostile.click(controls["load"])
        # Either way the click is answered in the status line: an error, or (the bug) "loaded".
        wait_until(
            lambda: (
                "⚠" in studio.presets_panel.status_text
                or "outside" in studio.presets_panel.status_text
            )
        )
        assert studio.params.get() == before, (
            f"a client set the preset dropdown to {ref!r} and Load read that file, outside "
            f"the presets folder: {studio.presets_panel.status_text!r}"
        )


#: What the python tag of the hostile upload would create if it ran.
UPLOAD_MARKER = Path(tempfile.gettempdir()) / f"isp-studio-upload-marker-{os.getpid()}"


@pytest.mark.parametrize(
    ("filename", "content", "expected"),
    [
        ("big.yaml", b"schema_version: 1\n" + b"#" * MAX_PRESET_BYTES, "limit"),
        (
            "tag.yaml",
            b"schema_version: 1\nhard: !!python/object/apply:os.system [touch "
            + str(UPLOAD_MARKER).encode()
            + b"]\n",
            "YAML tag not allowed",
        ),
        ("bad.yaml", b"schema_version: 1\nhard: {alpha: -1}\n", "hard.alpha"),
        ("float_tag.yaml", b"schema_version: 1\nhard: {alpha: !!float x}\n", "float_tag.yaml"),
        ("binary.yaml", bytes(range(256)) * 4, "UTF-8"),
        ("../../escape.yaml", b"schema_version: 1\nhard: {alpha: -1}\n", "hard.alpha"),
    ],
    ids=["oversized", "python-tag", "invalid", "bad-float-tag", "binary", "escaping-filename"],
)
def test_a_hostile_upload_is_refused_shown_and_keeps_the_state(
    studio: Studio,
    hostile: HostileClient,
    filename: str,
    content: bytes,
    expected: str,
) -> None:
    before = studio.params.get()
    status_before = studio.presets_panel.status_text
    hostile.upload(studio.presets_panel.controls["upload"], filename, content)
    try:
        wait_until(lambda: studio.presets_panel.status_text != status_before, timeout_s=5.0)
    except AssertionError:
        raise AssertionError(
            f"uploading {filename} ({len(content)} bytes) left the status line unchanged: "
            "the refusal is not shown (did the upload callback raise?)"
        ) from None
    assert "⚠" in studio.presets_panel.status_text
    assert expected in studio.presets_panel.status_text
    assert studio.params.get() is before
    assert not UPLOAD_MARKER.exists()
    assert sorted(os.listdir(studio.presets_panel._presets_dir)) == ["default.yaml"]


@pytest.mark.parametrize(
    ("declared", "sent"),
    [(100 * 2**20, 2**16), (200, 8 * MAX_PRESET_BYTES), (1000, 0)],
    ids=["declared-too-big", "lies-about-its-size", "more-parts-than-bytes"],
)
def test_an_oversized_upload_is_dropped_before_the_server_holds_it(
    studio: Studio, hostile: HostileClient, declared: int, sent: int
) -> None:
    # viser buffers every part until the upload is complete; the studio drops a transfer over
    # the limit as soon as its declared size or its received bytes say so.
    before = studio.params.get()
    upload = studio.presets_panel.controls["upload"]
    if sent:
        hostile.upload(upload, "huge.yaml", b"#" * sent, declared_bytes=declared)
    else:  # 5000 empty parts announced for a 1000-byte file
        hostile.upload(upload, "huge.yaml", b"", declared_bytes=declared, part_count=5000)
    wait_until(lambda: "upload dropped" in studio.presets_panel.status_text)
    assert "huge.yaml" in studio.presets_panel.status_text
    assert studio.server.gui._current_file_upload_states == {}
    assert studio.params.get() is before


def test_an_exception_in_a_tick_is_logged_shown_and_the_studio_keeps_serving_and_resets(
    studio: Studio,
) -> None:
    records: list[logging.LogRecord] = []
    handler = logging.Handler(logging.ERROR)
    handler.emit = records.append  # type: ignore[method-assign]
    logging.getLogger().addHandler(handler)
    try:
        session = studio.sim.session
        real_frame = session.world.frame
        # A NaN reaching the pipeline from the world: refused at its boundary, not propagated.
        session.world.frame = lambda: replace(real_frame(), desired_accel=float("nan"))
        studio.post(Step())
        wait_until(lambda: studio.sim.status.error is not None)
    finally:
        logging.getLogger().removeHandler(handler)
    assert "frame.desired_accel must be finite" in studio.sim.status.error
    assert not studio.sim.status.playing
    failures = [
        r for r in records if r.name == "isp_studio.server" and "tick failed" in r.getMessage()
    ]
    assert failures and failures[0].exc_info is not None  # logged with its traceback
    wait_until(lambda: "frame.desired_accel must be finite" in studio.sim_panel.status_text)
    assert studio.sim.alive and studio.display.alive
    port = studio.server.get_port()
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10) as response:
        assert response.status == 200  # still serving
    studio.post(Reset())
    studio.post(Step())
    # The status's tick number, not the metrics' frame count: the count goes up inside the tick,
    # before the session keeps the tick as its last one.
    wait_until(lambda: studio.sim.session is not session and studio.sim.status.tick_id == 1)
    assert studio.sim.session.metrics.frames == 1
    assert studio.sim.status.error is None
    assert studio.sim.session.last is not None
    command = studio.sim.session.last.command
    assert command.accel == command.accel  # not NaN
