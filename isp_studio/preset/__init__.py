"""Preset files <-> `Params`: strict validation, full-snapshot dumps, atomic saves, ROS import.

A preset file (schema v1, docs/architecture.md) is YAML read with a `yaml.SafeLoader`
subclass only. Its schema is not written by hand: `_PresetFile`, a msgspec Struct, is built at
import time from the parameter declarations in `isp.params` (bounds, open/closed ends, closed
choices, defaults, help text), and a file is decoded with `msgspec.convert(..., strict=True)`.
`from_nested` then builds the `Params` and checks the cross-field rules (`range_min <=
range_max`).

Contracts:

- Every refusal is one `PresetError` line `<file>: <key path>: <rule>` (or `<file>: line N:
  ...` for YAML syntax), never a traceback: malformed YAML, an empty file, a top level that is
  not a mapping, invalid UTF-8, a file over `MAX_PRESET_BYTES`, a YAML tag that safe loading
  does not know (`!!python/object...`: refused, nothing is constructed or executed), aliases,
  duplicate keys, a missing or wrong `schema_version`, an unknown section or key, a wrong type
  (a bool is never a number, `2.0` is not an integer), NaN or ±inf anywhere, a value out of its
  declared bounds, a reversed range, an unknown scenario or metric in the regression block, a
  key or string holding a lone surrogate (`"\\ud800"`: no character, UTF-8 cannot encode it).
  An escaped surrogate pair (`"\\ud83d\\ude00"`, as JSON writes it) is read as its character.
  The line is always text UTF-8 can encode (a file name's undecodable bytes are escaped).
- Floats may be written as YAML 1.2 does (`1e-3`); YAML 1.1, and so plain PyYAML, would read
  that as a string.
- `dump_preset` writes a full snapshot (every declared key, in declaration order) with `repr`
  floats, so `preset_from_text(dump_preset(p), ...) == p` exactly (tested with hypothesis).
- `save_preset` never leaves a partial or empty preset, even when the process is killed
  mid-save: it writes a hidden temp file in the same folder, fsyncs it and renames it over the
  target (`os.replace`, atomic on POSIX), then fsyncs the folder. Readers see the old file or
  the new one, nothing in between.

Where presets live (`store`): a name is looked up in the user presets folder first
(`--presets-dir`, else `$ISP_STUDIO_PRESETS_DIR`, else `./presets` when the working directory
has one, else the per-user data folder of platformdirs), then in the presets shipped with the
package (`isp_studio/shipped_presets/`, package data). Saves go to the user folder only: a
folder inside the installed package is refused. A reference that is not a name is a path.

Modules: `model` (Preset, regression entries, names, PresetError), `schema` (the msgspec schema
derived from the declarations, validation, error translation), `yamlio` (the hardened loader
and the dumper), `store` (folders, lookup, loading, atomic saves), `diff`, `ros` (import of the
reference ROS parameter files).
"""

from .diff import Change, diff_params, format_change
from .model import (
    EXPECTABLE_METRICS,
    MAX_PRESET_BYTES,
    NAME_PATTERN,
    SCHEMA_VERSION,
    Expectation,
    Preset,
    PresetError,
    RegressionEntry,
    check_name,
)
from .ros import import_ros, import_ros_files
from .schema import preset_json_schema
from .store import (
    PRESETS_DIR_ENV,
    SHIPPED_PRESETS_DIR,
    PresetFolders,
    Where,
    display_path,
    folders_of,
    list_presets,
    load_preset,
    preset_from_text,
    resolve_preset,
    save_preset,
    user_presets_dir,
)
from .yamlio import dump_preset

__all__ = [
    "EXPECTABLE_METRICS",
    "MAX_PRESET_BYTES",
    "NAME_PATTERN",
    "PRESETS_DIR_ENV",
    "SCHEMA_VERSION",
    "SHIPPED_PRESETS_DIR",
    "Change",
    "Expectation",
    "Preset",
    "PresetError",
    "PresetFolders",
    "RegressionEntry",
    "Where",
    "check_name",
    "diff_params",
    "display_path",
    "dump_preset",
    "folders_of",
    "format_change",
    "import_ros",
    "import_ros_files",
    "list_presets",
    "load_preset",
    "preset_from_text",
    "preset_json_schema",
    "resolve_preset",
    "save_preset",
    "user_presets_dir",
]
