"""The path a user takes: build the wheel, install it into a fresh venv, use it from elsewhere.

What "fresh" means here: a new venv (`python -m venv --without-pip`) whose only isp_studio is
the one pip installs from the wheel just built. Its third-party dependencies are the test venv's
own: a `.pth` file adds a folder of links to the test venv's site-packages, minus isp-studio
itself, so pip resolves the wheel's declared requirements against them offline
(`--no-index`: a requirement the wheel names and the test venv lacks fails the install, and so
does a wheel that cannot be installed). Downloading numpy, OpenCV and viser into every test run
would take minutes and the network.

From a temporary folder outside the repository, with HOME in a temporary folder and no
`ISP_STUDIO_PRESETS_DIR`: `isp-studio --version`, `check default`, `run --scenario head_on
--json`, `serve` (the page fetched over HTTP), and a save through the studio's Save path
(`PresetsPanel.save`, what the Save button calls) in the installed package. Then every file is
accounted for: nothing new inside the installed package, the saved preset in the per-user
folder, nothing else anywhere.

It takes 30-70 s, most of it `check default` in its worker processes (timings are printed with
`pytest -s`), so scripts/test.sh runs this module in a pytest of its own beside the main pass
and folds its result into its last line.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import sysconfig
import time
import urllib.request
from pathlib import Path
from typing import Any

import pytest

import isp_studio

REPO = Path(isp_studio.__file__).resolve().parents[1]

pytestmark = pytest.mark.slow

#: Saves a preset through the studio's own Save path, in the installed package.
SAVE_SCRIPT = """
import viser
from isp_studio.preset import PresetFolders, load_preset
from isp_studio.server import Studio

folders = PresetFolders.default()  # what `isp-studio serve` uses without --presets-dir
server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
try:
    studio = Studio(server, preset=load_preset("default", folders), presets_dir=folders,
                    playing=False)
    studio.presets_panel.controls["name"].value = "mine"
    print("saved", studio.presets_panel.save())
    print("status", studio.presets_panel.status_text)
finally:
    server.stop()
"""


def _files(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*") if not p.is_dir()}


def _run(argv: list[str], **kwargs: Any) -> subprocess.CompletedProcess[str]:
    return subprocess.run(argv, capture_output=True, text=True, timeout=180, **kwargs)


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """Build, install and use the wheel; record what every step printed and how long it took."""
    root = tmp_path_factory.mktemp("user-path")
    timings: dict[str, float] = {}

    def timed(step: str, argv: list[str], **kwargs: Any) -> subprocess.CompletedProcess[str]:
        started = time.perf_counter()
        result = _run(argv, **kwargs)
        timings[step] = time.perf_counter() - started
        assert result.returncode == 0, f"{step}: exit {result.returncode}\n{result.stderr}"
        return result

    # The sources a wheel is built from, copied out of the checkout (so nothing is written into
    # it, and the wheel cannot pick up files beside the package).
    source = root / "source"
    source.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(REPO / name, source / name)
    shutil.copytree(
        REPO / "isp_studio", source / "isp_studio", ignore=shutil.ignore_patterns("__pycache__")
    )
    dist = root / "dist"
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "--no-input"]
    timed(
        "build wheel",
        [*pip, "wheel", "--quiet", "--no-deps", "--no-build-isolation", "-w", dist, source],
    )
    (wheel,) = dist.glob("isp_studio-*.whl")

    venv = root / "venv"
    timed("create venv", [sys.executable, "-m", "venv", "--without-pip", venv])
    python = venv / "bin" / "python"
    site = Path(
        _run(
            [python, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"]
        ).stdout.strip()
    )
    deps = root / "deps"
    deps.mkdir()
    ours = re.compile(r"^(isp_studio|__editable__)", re.IGNORECASE)
    for entry in Path(sysconfig.get_path("purelib")).iterdir():
        if not ours.match(entry.name):
            (deps / entry.name).symlink_to(entry)
    (site / "test-deps.pth").write_text(f"{deps}\n")
    timed("install wheel", [*pip, "--python", python, "install", "--quiet", "--no-index", wheel])
    package = site / "isp_studio"
    package_files = _files(package)

    home, work = root / "home", root / "work"
    home.mkdir()
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if not k.startswith(("ISP_STUDIO_", "XDG_"))}
    env.update(HOME=str(home), PYTHONWARNINGS="error")
    cli = str(venv / "bin" / "isp-studio")
    where = timed(
        "import",
        [python, "-c", "import isp_studio, importlib.metadata as m; "
         "print(isp_studio.__file__); print(m.version('isp-studio'))"],
        cwd=work, env=env,
    )  # fmt: skip
    version = timed("--version", [cli, "--version"], cwd=work, env=env)
    check = timed("check default", [cli, "check", "default", "--no-progress"], cwd=work, env=env)
    run = timed("run head_on", [cli, "run", "--scenario", "head_on", "--json"], cwd=work, env=env)

    started = time.perf_counter()
    serve = subprocess.Popen(
        [cli, "serve", "--port", "0"],
        cwd=work,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert serve.stdout is not None
        served: list[str] = []
        for line in serve.stdout:
            served.append(line)
            if "presets are saved to" in line:
                break
        timings["serve to URL"] = time.perf_counter() - started
        url = re.search(r"serving on (http://\S+)", "".join(served))
        assert url, "".join(served)
        with urllib.request.urlopen(url.group(1), timeout=10) as response:
            page = response.read().decode("utf-8", "replace")
            page_status = response.status
    finally:
        serve.send_signal(signal.SIGTERM)
        serve_err = serve.communicate(timeout=30)[1]
    save = timed("save", [python, "-c", SAVE_SCRIPT], cwd=work, env=env)
    result = {
        "where": where.stdout.split(),
        "site": site,
        "version": version.stdout.strip(),
        "check": check.stdout,
        "run": json.loads(run.stdout),
        "serve": {"lines": served, "status": page_status, "page": page, "rc": serve.returncode},
        "serve_err": serve_err,
        "save": save.stdout,
        "package": package,
        "package_before": package_files,
        "package_after": _files(package),
        "home": home,
        "work": work,
        "timings": timings,
    }
    # Shown with -s (speed goals are not asserted in tests: the machine may be loaded).
    print("user path:", ", ".join(f"{step} {s:.1f} s" for step, s in timings.items()))
    return result


def test_the_fresh_venv_imports_isp_studio_from_the_wheel(installed: dict[str, Any]) -> None:
    module, version = installed["where"]
    assert Path(module).is_relative_to(installed["site"])
    assert version == isp_studio.__version__
    assert installed["version"] == f"isp-studio {isp_studio.__version__}"
    shipped = {p for p in installed["package_before"] if p.startswith("shipped_presets/")}
    expected = {
        f"shipped_presets/{p.name}" for p in (REPO / "isp_studio/shipped_presets").glob("*.yaml")
    }
    assert shipped == expected and "shipped_presets/default.yaml" in shipped


def test_check_default_passes_from_an_outside_folder(installed: dict[str, Any]) -> None:
    lines = installed["check"].splitlines()
    assert re.fullmatch(r"\d+ passed, 0 failed in [\d.]+ s", lines[-1]), lines[-1]
    assert all(line.split()[0] == "default" for line in lines[1:-1])


def test_run_head_on_prints_the_metrics(installed: dict[str, Any]) -> None:
    metrics = installed["run"]
    assert metrics["scenario"] == "head_on" and metrics["preset"] == "default"
    assert metrics["collisions"] == 0 and metrics["frames"] > 0


def test_serve_prints_the_url_and_serves_the_page(installed: dict[str, Any]) -> None:
    serve = installed["serve"]
    assert serve["status"] == 200
    assert "<html" in serve["page"].lower() and "viser" in serve["page"].lower()
    assert serve["rc"] == 0, installed["serve_err"]
    user_folder = installed["home"] / ".local/share/isp-studio/presets"
    assert f"isp-studio: presets are saved to {user_folder}\n" in serve["lines"]


def test_every_file_went_where_it_belongs(installed: dict[str, Any]) -> None:
    saved = installed["home"] / ".local/share/isp-studio/presets/mine.yaml"
    assert f"saved {saved}" in installed["save"].splitlines()
    assert "name: mine" in saved.read_text()
    # Nothing was written inside the installed package (pip compiled its bytecode at install).
    assert installed["package_after"] == installed["package_before"]
    assert _files(installed["home"]) == {".local/share/isp-studio/presets/mine.yaml"}
    assert _files(installed["work"]) == set()
