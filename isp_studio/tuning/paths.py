"""Where tuning writes: the user's data folder (never inside the installed package).

`platformdirs.user_data_dir("isp-studio")` (on Linux `$XDG_DATA_HOME/isp-studio`, by default
`~/.local/share/isp-studio`) holds `studies/` (one Optuna journal file per study, and the
report's plots), `presets/` (the presets `tune` writes) and `compare/` (compare's plots).
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["compare_dir", "data_dir", "studies_dir", "user_presets_dir"]


def data_dir() -> Path:
    """The user's isp-studio data folder (not created)."""
    import platformdirs

    return Path(platformdirs.user_data_dir("isp-studio", appauthor=False))


def _made(path: Path) -> Path:
    path.mkdir(parents=True, exist_ok=True)
    return path


def studies_dir() -> Path:
    """`<data>/studies`, created if missing."""
    return _made(data_dir() / "studies")


def user_presets_dir() -> Path:
    """`<data>/presets`, created if missing: where `tune` writes the presets it finds."""
    return _made(data_dir() / "presets")


def compare_dir() -> Path:
    """`<data>/compare`, created if missing: compare's trajectory plots."""
    return _made(data_dir() / "compare")
