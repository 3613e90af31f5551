"""The direction of imports (docs/architecture.md): isp ← sim2d ← runtime ← panels ← server."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import isp_studio

PACKAGE = Path(isp_studio.__file__).parent
FORBIDDEN_IN_ISP = re.compile(
    r"^\s*(import|from)\s+(viser|pymunk)\b|isp_studio\.(sim2d|sim|runtime|panels|server|preset|cli)\b"
    r"|^\s*from\s+\.\.\s+import|^\s*from\s+\.\.(sim2d|sim|runtime|panels|server|preset|cli)\b",
    re.MULTILINE,
)


def _modules_after_import(module: str) -> set[str]:
    code = f"import sys, {module}; print('\\n'.join(sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return set(out.stdout.split())


def test_importing_the_library_loads_neither_viser_nor_pymunk():
    loaded = _modules_after_import("isp_studio.isp")
    assert not {m for m in loaded if m.split(".")[0] in ("viser", "pymunk")}
    assert not {
        m
        for m in loaded
        if m.startswith(
            (
                "isp_studio.sim2d",
                "isp_studio.sim.",
                "isp_studio.runtime",
                "isp_studio.panels",
                "isp_studio.server",
            )
        )
    }


def test_no_file_under_isp_imports_viser_pymunk_or_a_layer_above():
    offenders = [
        path.name
        for path in (PACKAGE / "isp").rglob("*.py")
        if FORBIDDEN_IN_ISP.search(path.read_text(encoding="utf-8"))
    ]
    assert offenders == []


def test_headless_layers_never_import_viser():
    loaded = _modules_after_import("isp_studio.runtime")
    assert not {m for m in loaded if m.split(".")[0] == "viser"}


def test_recording_never_imports_viser():
    modules = ", ".join(
        f"isp_studio.recording.{name}" for name in ("writer", "reader", "replay", "source")
    )
    loaded = _modules_after_import(modules)
    assert "isp_studio.recording.source" in loaded
    viser_or_panels = {
        m for m in loaded if m.split(".")[0] == "viser" or m.startswith("isp_studio.panels")
    }
    assert not viser_or_panels


def test_the_forbidden_pattern_catches_what_it_should():
    assert FORBIDDEN_IN_ISP.search("import viser\n")
    assert FORBIDDEN_IN_ISP.search("from pymunk import Space\n")
    assert FORBIDDEN_IN_ISP.search("from ..sim2d import World\n")
    assert FORBIDDEN_IN_ISP.search("from ..sim.camera import CameraRig\n")
    assert FORBIDDEN_IN_ISP.search("from isp_studio.sim import truth\n")
    assert not FORBIDDEN_IN_ISP.search("from .camera import PinholeCamera\n")
    assert not FORBIDDEN_IN_ISP.search("import numpy as np\n")
