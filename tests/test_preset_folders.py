"""Where presets live: the user folder's rule, lookup order, saves, and check without names."""

from __future__ import annotations

import io
from pathlib import Path

import pytest

from isp_studio import check
from isp_studio.isp.params import Params
from isp_studio.preset import (
    PRESETS_DIR_ENV,
    SHIPPED_PRESETS_DIR,
    Preset,
    PresetError,
    PresetFolders,
    list_presets,
    load_preset,
    resolve_preset,
    save_preset,
    user_presets_dir,
)
from isp_studio.runtime import METRIC_KEYS

SHIPPED = sorted(p.stem for p in SHIPPED_PRESETS_DIR.glob("*.yaml"))


@pytest.fixture
def elsewhere(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A working directory without ./presets, HOME in a temp folder, no env variable."""
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.delenv("XDG_DATA_HOME", raising=False)
    monkeypatch.delenv(PRESETS_DIR_ENV, raising=False)
    return tmp_path


def test_the_user_folder_is_the_option_then_the_env_then_local_presets_then_per_user(
    elsewhere: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    per_user = elsewhere / "home" / ".local" / "share" / "isp-studio" / "presets"
    assert user_presets_dir() == per_user
    (elsewhere / "work" / "presets").mkdir()
    assert user_presets_dir() == elsewhere / "work" / "presets"
    monkeypatch.setenv(PRESETS_DIR_ENV, str(elsewhere / "from_env"))
    assert user_presets_dir() == elsewhere / "from_env"
    assert user_presets_dir(elsewhere / "option") == elsewhere / "option"
    monkeypatch.setenv(PRESETS_DIR_ENV, "")  # empty: as if unset
    assert user_presets_dir() == elsewhere / "work" / "presets"


def test_the_shipped_presets_are_package_data() -> None:
    assert SHIPPED_PRESETS_DIR.parent.name == "isp_studio"
    assert "default" in SHIPPED
    assert load_preset("default", SHIPPED_PRESETS_DIR).regression


def test_names_are_looked_up_in_the_user_folder_first_then_the_shipped_ones(
    tmp_path: Path,
) -> None:
    folders = PresetFolders(user=tmp_path / "mine")
    assert list_presets(folders) == SHIPPED  # the user folder does not exist yet
    assert resolve_preset("default", folders) == SHIPPED_PRESETS_DIR / "default.yaml"

    sharp = Params().replace("hard.alpha", 40.0)
    path = save_preset(Preset(name="default", params=sharp), folders)
    assert path == tmp_path / "mine" / "default.yaml"  # created on the first save
    save_preset(Preset(name="extra"), folders)
    assert load_preset("default", folders).params == sharp
    assert list_presets(folders) == sorted({*SHIPPED, "extra"})
    assert load_preset("default", SHIPPED_PRESETS_DIR).params != sharp  # untouched


def test_a_folder_alone_does_not_fall_back_to_the_shipped_presets(tmp_path: Path) -> None:
    with pytest.raises(PresetError, match=r"no preset named 'default' in .*/ \(available: none\)"):
        load_preset("default", tmp_path)
    folders = PresetFolders(user=tmp_path)
    with pytest.raises(PresetError, match="then the shipped presets \\(available: agile"):
        load_preset("nope", folders)


@pytest.mark.parametrize(
    "folder", [SHIPPED_PRESETS_DIR, SHIPPED_PRESETS_DIR.parent, SHIPPED_PRESETS_DIR / "sub"]
)
def test_saves_never_write_inside_the_package(folder: Path) -> None:
    before = sorted(SHIPPED_PRESETS_DIR.parent.rglob("*.yaml"))
    with pytest.raises(PresetError, match="inside the installed isp-studio package"):
        save_preset(Preset(name="intruder"), PresetFolders(user=folder))
    assert sorted(SHIPPED_PRESETS_DIR.parent.rglob("*.yaml")) == before
    assert not (SHIPPED_PRESETS_DIR / "sub").exists()


def test_a_save_without_folders_goes_to_the_default_user_folder(elsewhere: Path) -> None:
    path = save_preset(Preset(name="tuned"))
    assert path == elsewhere / "home" / ".local/share/isp-studio/presets/tuned.yaml"
    assert load_preset("tuned").name == "tuned"


def test_check_without_names_checks_every_preset_and_says_from_where(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    replayed: list[str] = []

    def fake_replay(preset, entry, *, perturbation=None):
        replayed.append(preset.name)
        metrics = dict.fromkeys(METRIC_KEYS, 0)
        return check._evaluate(preset.name, entry, metrics, perturbation)

    monkeypatch.setattr(check, "replay", fake_replay)
    user = tmp_path / "user"
    shipped_default = load_preset("default", SHIPPED_PRESETS_DIR)
    save_preset(Preset(name="default", regression=shipped_default.regression[:1]), user)
    save_preset(Preset(name="mine", regression=shipped_default.regression[:2]), user)
    out = io.StringIO()
    check.run_check([], presets_dir=PresetFolders(user=user), progress=False, stream=out)
    lines = out.getvalue().splitlines()
    shipped_rest = [name for name in SHIPPED if name != "default"]
    assert lines[-2] == (
        f"checked every preset: {', '.join(shipped_rest)} shipped; default, mine in {user}/"
    )
    # The user's default replaces the shipped one: its one entry, not the shipped six.
    assert replayed.count("default") == 1
    assert replayed.count("mine") == 2
