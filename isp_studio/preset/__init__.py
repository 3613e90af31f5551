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
"""

from .diff import Change, diff_params, format_value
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
    PRESETS_DIR,
    list_presets,
    load_preset,
    preset_from_text,
    resolve_preset,
    save_preset,
)
from .yamlio import dump_preset

__all__ = [
    "EXPECTABLE_METRICS",
    "MAX_PRESET_BYTES",
    "NAME_PATTERN",
    "PRESETS_DIR",
    "SCHEMA_VERSION",
    "Change",
    "Expectation",
    "Preset",
    "PresetError",
    "RegressionEntry",
    "check_name",
    "diff_params",
    "dump_preset",
    "format_value",
    "import_ros",
    "import_ros_files",
    "list_presets",
    "load_preset",
    "preset_from_text",
    "preset_json_schema",
    "resolve_preset",
    "save_preset",
]
