"""Where tuning writes: the user's data folder (never inside the installed package).

`platformdirs.user_data_dir("isp-studio")` (on Linux `$XDG_DATA_HOME/isp-studio`, by default
`~/.local/share/isp-studio`) holds `studies/` (one Optuna journal file per study, and the
report's plots) and `compare/` (compare's plots). The presets `tune` writes go to the user
presets folder of `isp_studio.preset` (`--presets-dir`, `$ISP_STUDIO_PRESETS_DIR`, `./presets`,
else `<data>/presets`), where every command looks names up.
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
    """The user presets folder (`preset.user_presets_dir`), created if missing: where `tune`
    writes the presets it finds, so that `check`, `compare` and the studio find them by name."""
    from ..preset import user_presets_dir as presets_folder

    return _made(presets_folder())


def compare_dir() -> Path:
    """`<data>/compare`, created if missing: compare's trajectory plots."""
    return _made(data_dir() / "compare")
