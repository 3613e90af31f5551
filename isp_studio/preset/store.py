"""Preset files on disk: names, lookup, loading, and atomic pid-tagged saves."""

from __future__ import annotations

import contextlib
import os
import tempfile
import threading
from pathlib import Path

from .model import _NAME_RE, NAME_PATTERN, Preset, PresetError, _default_name, check_name
from .schema import _preset_from_data
from .yamlio import _parse_yaml, _read_file, dump_preset

#: The folder of the shipped presets (package data).
PRESETS_DIR = Path(__file__).resolve().parents[1] / "shipped_presets"

#: Saves in this process take turns, so one can clear the stale temp files of killed ones
#: (temp files carry their process id: another process's are cleared once it is gone).
_SAVE_LOCK = threading.Lock()

_UPLOAD = "<upload>"


def _display(path: Path) -> str:
    """A path as shown in messages: relative to the working directory when below it."""
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except (ValueError, OSError):
        return str(path)


def list_presets(presets_dir: Path = PRESETS_DIR) -> list[str]:
    """Sorted names of the `<name>.yaml` files in `presets_dir` ([] if it does not exist)."""
    try:
        paths = list(Path(presets_dir).iterdir())
    except OSError:
        return []
    return sorted(
        p.stem for p in paths if p.suffix == ".yaml" and _NAME_RE.fullmatch(p.stem) and p.is_file()
    )


def resolve_preset(ref: str, presets_dir: Path = PRESETS_DIR) -> Path:
    """The file a preset reference names.

    A `ref` that fullmatches `NAME_PATTERN` is `presets_dir/<ref>.yaml`; anything else is a path
    to a `.yaml`/`.yml` file.

    Raises:
        PresetError: for an empty ref, a name with no file ("no preset named X in presets/
            (available: ...)"), a path that is not a .yaml file or does not exist.
    """
    if not isinstance(ref, str) or not ref:
        raise PresetError("preset", f"empty preset reference {ref!r}")
    if "\x00" in ref:
        raise PresetError(repr(ref), "a preset reference cannot contain NUL")
    presets_dir = Path(presets_dir)
    if _NAME_RE.fullmatch(ref):
        path = presets_dir / f"{ref}.yaml"
        if not path.is_file():
            available = ", ".join(list_presets(presets_dir)) or "none"
            raise PresetError(
                ref, f"no preset named {ref!r} in {_display(presets_dir)}/ (available: {available})"
            )
        return path
    path = Path(ref)
    if path.suffix.lower() not in (".yaml", ".yml"):
        raise PresetError(
            ref, f"not a preset name ({NAME_PATTERN}) nor a path to a .yaml or .yml file"
        )
    if not path.is_file():
        raise PresetError(ref, "no such file")
    return path


def load_preset(ref: str, presets_dir: Path = PRESETS_DIR) -> Preset:
    """Read and validate the preset `ref` names (see `resolve_preset`).

    A missing `name` in the file defaults to the file's stem.

    Raises:
        PresetError: one line naming the file, the key path and the rule.
    """
    path = resolve_preset(ref, presets_dir)
    source = _display(path)
    data = _read_file(path, source)
    return _preset_from_data(_parse_yaml(data, source), source, _default_name(path.stem))


def preset_from_text(text: str | bytes, source: str = _UPLOAD) -> Preset:
    """Validate a preset given as text or bytes (the studio's upload); `source` names it.

    A missing `name` defaults to the stem of `source` when that is a valid name, else
    `untitled`.

    Raises:
        PresetError: one line naming `source`, the key path and the rule.
    """
    raw = _parse_yaml(text, source)
    return _preset_from_data(raw, source, _default_name(Path(source).stem))


def save_preset(
    preset: Preset, presets_dir: Path = PRESETS_DIR, *, overwrite: bool = False
) -> Path:
    """Write `preset` to `presets_dir/<name>.yaml` atomically and return the path.

    The text is validated by loading it back before anything is written. It goes to a hidden
    temp file in the same folder (`.<name>.<pid>.*.tmp`), is flushed and fsynced, renamed over the
    target with `os.replace`, and the folder is fsynced. On any error the temp file is removed
    and the previous version of the preset is untouched; a killed process can at worst leave a
    hidden temp file, never a partial preset. A new file gets mode 0644, a replaced one keeps
    its mode.

    Args:
        preset: what to save; its name must match `NAME_PATTERN`.
        presets_dir: the folder (must exist).
        overwrite: replace an existing preset of that name.

    Raises:
        PresetError: for an invalid name, an existing file without `overwrite`, or an OS error.
    """
    presets_dir = Path(presets_dir)
    name = check_name(preset.name, _display(presets_dir))
    target = presets_dir / f"{name}.yaml"
    source = _display(target)
    if target.exists() and not overwrite:
        raise PresetError(source, "exists (save with overwrite to replace it)")
    text = dump_preset(preset)
    check = preset_from_text(text, source)
    if check.params != preset.params or check.regression != preset.regression:
        raise PresetError(source, "internal error: the dumped preset does not load back equal")
    data = text.encode("utf-8")
    try:
        mode = target.stat().st_mode & 0o7777
    except OSError:
        mode = 0o644
    with _SAVE_LOCK:
        for stale in presets_dir.glob(f".{name}.*.tmp"):
            if _is_stale(stale):
                stale.unlink(missing_ok=True)
        return _write_atomically(presets_dir, target, data, mode, name, source)


def _is_stale(temp: Path) -> bool:
    """Whether a temp file `.<name>.<pid>.<random>.tmp` belongs to no save in progress.

    A save in this process holds `_SAVE_LOCK` while its file exists, so one of ours is stale;
    another process's is stale once that process is gone (a killed save never renames its
    file). A live other process's file is left alone: it may be mid-write.
    """
    parts = temp.name.split(".")
    try:
        pid = int(parts[2])
    except (IndexError, ValueError):  # not written by this code
        return True
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:  # alive, another user's
        return False
    return False


def _write_atomically(
    presets_dir: Path, target: Path, data: bytes, mode: int, name: str, source: str
) -> Path:
    """Temp file, fsync, rename over `target`, fsync the folder (see `save_preset`)."""
    tmp_path: str | None = None
    try:
        fd, tmp_path = tempfile.mkstemp(
            dir=presets_dir, prefix=f".{name}.{os.getpid()}.", suffix=".tmp"
        )
        with os.fdopen(fd, "wb") as file:
            file.write(data)
            file.flush()
            os.fchmod(file.fileno(), mode)
            os.fsync(file.fileno())
        os.replace(tmp_path, target)
        tmp_path = None
        _fsync_dir(presets_dir)
    except OSError as err:
        raise PresetError(source, f"cannot save: {err.strerror or err}") from None
    finally:
        if tmp_path is not None:
            with contextlib.suppress(OSError):
                os.unlink(tmp_path)
    return target


def _fsync_dir(directory: Path) -> None:
    """Make a rename in `directory` durable (POSIX; a no-op where folders cannot be opened)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
