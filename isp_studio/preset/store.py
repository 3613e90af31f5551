"""Preset files on disk: names, lookup, loading, and atomic pid-tagged saves."""

from __future__ import annotations

import contextlib
import importlib.resources
import os
import tempfile
import threading
from dataclasses import dataclass
from pathlib import Path

from .model import NAME_PATTERN, NAME_RE, Preset, PresetError, check_name, default_name
from .schema import preset_from_data
from .yamlio import dump_preset, parse_yaml, read_preset_file

#: The presets shipped with the package (package data; read only: nothing is saved there).
SHIPPED_PRESETS_DIR = Path(str(importlib.resources.files("isp_studio") / "shipped_presets"))

#: The environment variable naming the user presets folder (`--presets-dir` wins over it).
PRESETS_DIR_ENV = "ISP_STUDIO_PRESETS_DIR"

#: The installed package's folder: no save may write below it.
_PACKAGE_DIR = Path(__file__).resolve().parents[1]

#: Saves in this process take turns, so one can clear the stale temp files of killed ones
#: (temp files carry their process id: another process's are cleared once it is gone).
_SAVE_LOCK = threading.Lock()

_UPLOAD = "<upload>"


def user_presets_dir(presets_dir: str | os.PathLike[str] | None = None) -> Path:
    """The user presets folder: where names are looked up first and where presets are saved.

    In this order: `presets_dir` (the `--presets-dir` option) when given; else the folder in the
    environment variable `ISP_STUDIO_PRESETS_DIR` when set and not empty; else `./presets` when
    the working directory has such a folder; else the per-user data folder,
    `platformdirs.user_data_path("isp-studio") / "presets"` (`~/.local/share/isp-studio/presets`
    on Linux). The folder need not exist yet: the first save creates it.
    """
    if presets_dir is not None and str(presets_dir):
        return Path(presets_dir).expanduser()
    if from_env := os.environ.get(PRESETS_DIR_ENV):
        return Path(from_env).expanduser()
    local = Path.cwd() / "presets"
    if local.is_dir():
        return local
    import platformdirs  # only here: most commands never need it

    return platformdirs.user_data_path("isp-studio", appauthor=False) / "presets"


@dataclass(frozen=True)
class PresetFolders:
    """Where preset names are looked up (`user` first, then `shipped`) and saved (`user`).

    Attributes:
        user: the user presets folder (`user_presets_dir`); it need not exist.
        shipped: the presets shipped with the package, or None for `user` alone.
    """

    user: Path
    shipped: Path | None = SHIPPED_PRESETS_DIR

    @classmethod
    def default(cls, presets_dir: str | os.PathLike[str] | None = None) -> PresetFolders:
        """The user folder `user_presets_dir(presets_dir)`, then the shipped presets."""
        return cls(user=user_presets_dir(presets_dir))

    @property
    def search(self) -> tuple[Path, ...]:
        """The folders in lookup order (the shipped one once, even if it is also `user`)."""
        if self.shipped is None or _same_folder(self.user, self.shipped):
            return (self.user,)
        return (self.user, self.shipped)

    def folder_of(self, name: str) -> Path | None:
        """The first folder of `search` holding `<name>.yaml`, or None."""
        return next((f for f in self.search if (f / f"{name}.yaml").is_file()), None)

    def describe(self) -> str:
        """`<user>/, then the shipped presets` (for messages)."""
        text = f"{display_path(self.user)}/"
        return text + (", then the shipped presets" if len(self.search) > 1 else "")


#: Where names are looked up: one folder (a `Path`: that folder alone), `PresetFolders`, or None
#: for `PresetFolders.default()` (the user presets folder, then the shipped presets).
Where = Path | PresetFolders | None


def folders_of(where: Where) -> PresetFolders:
    """`where` as `PresetFolders` (see `Where`)."""
    if where is None:
        return PresetFolders.default()
    if isinstance(where, PresetFolders):
        return where
    return PresetFolders(user=Path(where), shipped=None)


def _same_folder(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve()
    except OSError:
        return False


def display_path(path: Path) -> str:
    """A path as shown in messages: relative to the working directory when below it."""
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except (ValueError, OSError):
        return str(path)


def _names_in(folder: Path) -> list[str]:
    try:
        paths = list(Path(folder).iterdir())
    except OSError:
        return []
    return [
        p.stem for p in paths if p.suffix == ".yaml" and NAME_RE.fullmatch(p.stem) and p.is_file()
    ]


def list_presets(where: Where = None) -> list[str]:
    """Sorted names of the `<name>.yaml` files in the folders of `where` (a name in several
    folders once); a folder that does not exist holds none."""
    return sorted({name for folder in folders_of(where).search for name in _names_in(folder)})


def resolve_preset(ref: str, where: Where = None) -> Path:
    """The file a preset reference names.

    A `ref` that fullmatches `NAME_PATTERN` is `<folder>/<ref>.yaml` in the first folder of
    `where` that has it (the user folder, then the shipped presets); anything else is a path to
    a `.yaml`/`.yml` file.

    Raises:
        PresetError: for an empty ref, a name with no file ("no preset named X in presets/
            (available: ...)"), a path that is not a .yaml file or does not exist.
    """
    if not isinstance(ref, str) or not ref:
        raise PresetError("preset", f"empty preset reference {ref!r}")
    if "\x00" in ref:
        raise PresetError(repr(ref), "a preset reference cannot contain NUL")
    folders = folders_of(where)
    if NAME_RE.fullmatch(ref):
        for folder in folders.search:
            path = folder / f"{ref}.yaml"
            if path.is_file():
                return path
        available = ", ".join(list_presets(folders)) or "none"
        raise PresetError(
            ref, f"no preset named {ref!r} in {folders.describe()} (available: {available})"
        )
    path = Path(ref)
    if path.suffix.lower() not in (".yaml", ".yml"):
        raise PresetError(
            ref, f"not a preset name ({NAME_PATTERN}) nor a path to a .yaml or .yml file"
        )
    if not path.is_file():
        raise PresetError(ref, "no such file")
    return path


def load_preset(ref: str, where: Where = None) -> Preset:
    """Read and validate the preset `ref` names (see `resolve_preset`).

    A missing `name` in the file defaults to the file's stem.

    Raises:
        PresetError: one line naming the file, the key path and the rule.
    """
    path = resolve_preset(ref, where)
    source = display_path(path)
    data = read_preset_file(path, source)
    return preset_from_data(parse_yaml(data, source), source, default_name(path.stem))


def preset_from_text(text: str | bytes, source: str = _UPLOAD) -> Preset:
    """Validate a preset given as text or bytes (the studio's upload); `source` names it.

    A missing `name` defaults to the stem of `source` when that is a valid name, else
    `untitled`.

    Raises:
        PresetError: one line naming `source`, the key path and the rule.
    """
    raw = parse_yaml(text, source)
    return preset_from_data(raw, source, default_name(Path(source).stem))


def save_preset(preset: Preset, where: Where = None, *, overwrite: bool = False) -> Path:
    """Write `preset` to `<user folder>/<name>.yaml` atomically and return the path.

    The user folder is the first folder of `where` (see `Where`; by default `user_presets_dir()`);
    it is created if missing. A folder inside the installed package (the shipped presets) is
    refused: saves never write there.

    The text is validated by loading it back before anything is written. It goes to a hidden
    temp file in the same folder (`.<name>.<pid>.*.tmp`), is flushed and fsynced, renamed over the
    target with `os.replace`, and the folder is fsynced. On any error the temp file is removed
    and the previous version of the preset is untouched; a killed process can at worst leave a
    hidden temp file, never a partial preset. A new file gets mode 0644, a replaced one keeps
    its mode.

    Args:
        preset: what to save; its name must match `NAME_PATTERN`.
        where: the folders (the preset goes to the user folder).
        overwrite: replace an existing preset of that name in the user folder.

    Raises:
        PresetError: for an invalid name, an existing file without `overwrite`, a folder inside
            the package, or an OS error.
    """
    presets_dir = folders_of(where).user
    name = check_name(preset.name, display_path(presets_dir))
    target = presets_dir / f"{name}.yaml"
    source = display_path(target)
    if _inside_package(presets_dir):
        raise PresetError(
            display_path(presets_dir),
            "is inside the installed isp-studio package: save to a user presets folder "
            f"(--presets-dir or {PRESETS_DIR_ENV})",
        )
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
    try:
        presets_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise PresetError(source, f"cannot create the folder: {err.strerror or err}") from None
    with _SAVE_LOCK:
        for stale in presets_dir.glob(f".{name}.*.tmp"):
            if _is_stale(stale):
                stale.unlink(missing_ok=True)
        return _write_atomically(presets_dir, target, data, mode, name, source)


def _inside_package(folder: Path) -> bool:
    try:
        return folder.resolve().is_relative_to(_PACKAGE_DIR)
    except OSError:
        return False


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
