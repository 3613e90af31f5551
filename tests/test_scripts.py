"""scripts/setup.sh installs only when needed, and serve.sh never installs the test extra.

The scripts run in a copy of the repository's skeleton whose `.venv/bin/python` and
`.venv/bin/isp-studio` are stand-ins that log how they were called, so a test can see every
install without installing anything.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

STAND_IN = """#!/usr/bin/env bash
echo "$(basename "$0") $*" >>"$(dirname "$0")/../../calls.log"
"""


@pytest.fixture
def checkout(tmp_path: Path) -> Path:
    (tmp_path / "scripts").mkdir()
    for script in ("setup.sh", "serve.sh"):
        shutil.copy2(REPO / "scripts" / script, tmp_path / "scripts" / script)
    shutil.copy2(REPO / "pyproject.toml", tmp_path / "pyproject.toml")
    bin_dir = tmp_path / ".venv" / "bin"
    bin_dir.mkdir(parents=True)
    for name in ("python", "isp-studio"):
        (bin_dir / name).write_text(STAND_IN)
        (bin_dir / name).chmod(0o755)
    return tmp_path


def calls(checkout: Path) -> list[str]:
    """The stand-ins' calls since the last look."""
    log = checkout / "calls.log"
    lines = log.read_text().splitlines() if log.exists() else []
    log.unlink(missing_ok=True)
    return lines


def run(checkout: Path, script: str, *args: str) -> None:
    subprocess.run(["bash", f"scripts/{script}", *args], cwd=checkout, check=True, timeout=30)


def test_setup_installs_once_per_pyproject_and_the_test_extra_only_when_asked(
    checkout: Path,
) -> None:
    run(checkout, "setup.sh")  # a .venv without a stamp: installed once
    assert calls(checkout) == ["python -m pip install --quiet -e ."]
    run(checkout, "setup.sh")
    assert calls(checkout) == []
    run(checkout, "setup.sh", "--test")
    assert calls(checkout) == ["python -m pip install --quiet -e .[test]"]
    run(checkout, "setup.sh", "--test")
    run(checkout, "setup.sh")  # the test install covers the plain one
    assert calls(checkout) == []
    with open(checkout / "pyproject.toml", "a") as file:
        file.write("# a new dependency\n")
    run(checkout, "setup.sh")
    assert calls(checkout) == ["python -m pip install --quiet -e ."]


def test_serve_installs_nothing_the_second_time_and_never_the_test_extra(checkout: Path) -> None:
    run(checkout, "serve.sh", "--port", "0")
    assert calls(checkout) == ["python -m pip install --quiet -e .", "isp-studio serve --port 0"]
    run(checkout, "serve.sh")
    assert calls(checkout) == ["isp-studio serve"]
