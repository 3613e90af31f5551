"""Shared test set-up: no test reads or writes the real user presets folder."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from isp_studio.preset import PRESETS_DIR_ENV


@pytest.fixture(autouse=True, scope="session")
def user_presets_folder(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """Point the user presets folder (in this process and the CLI processes tests start) at an
    empty temp folder for the whole session, so that a preset name resolves to the shipped
    presets and a save without a folder lands there, never in ~/.local/share/isp-studio."""
    folder = tmp_path_factory.mktemp("user-presets")
    before = os.environ.get(PRESETS_DIR_ENV)
    os.environ[PRESETS_DIR_ENV] = str(folder)
    yield folder
    if before is None:
        del os.environ[PRESETS_DIR_ENV]
    else:
        os.environ[PRESETS_DIR_ENV] = before
