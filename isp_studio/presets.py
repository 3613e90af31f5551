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

from __future__ import annotations

import contextlib
import dataclasses
import difflib
import math
import os
import re
import tempfile
import threading
import types
import typing
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec
import yaml

from .isp.params import (
    SECTION_NAMES,
    ParamError,
    Params,
    field_kind,
    from_nested,
    iter_leaves,
)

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
    "diff_params",
    "dump_preset",
    "import_ros",
    "import_ros_files",
    "list_presets",
    "load_preset",
    "preset_from_text",
    "preset_json_schema",
    "resolve_preset",
    "save_preset",
]

#: The folder of the shipped presets (the package is installed editable from the repository).
PRESETS_DIR = Path(__file__).resolve().parents[1] / "presets"

#: The schema version this module reads and writes.
SCHEMA_VERSION = 1

#: Preset names (and so file stems in presets/): no slash, dot, space or NUL can get through.
NAME_PATTERN = r"[A-Za-z0-9_-]{1,64}"

#: Saves in this process take turns, so one can clear the stale temp files of killed ones
#: (temp files carry their process id: another process's are cleared once it is gone).
_SAVE_LOCK = threading.Lock()
_NAME_RE = re.compile(NAME_PATTERN)

#: A preset is a few kB; anything much larger is not a preset (and is not parsed).
MAX_PRESET_BYTES = 256 * 1024

#: Metrics a regression entry may expect, and their kind. Each is a key of
#: `runtime.METRIC_KEYS` (a test checks it); the identity keys (scenario, preset, seed, agents)
#: are left out because they describe the run rather than measure it.
EXPECTABLE_METRICS: Mapping[str, type] = types.MappingProxyType(
    {
        "collisions": int,
        "reached_goal": bool,
        "time_to_goal_s": float,
        "min_ttc_s": float,
        "min_clearance_m": float,
        "path_length_m": float,
        "frames": int,
        "sim_time_s": float,
        "wall_time_s": float,
        "pipeline_ms_median": float,
        "pipeline_ms_p95": float,
        "tau_rel_error_median": float,
        "tau_rel_error_p90": float,
        "stopped_short": bool,
    }
)

_UPLOAD = "<upload>"


class PresetError(ValueError):
    """A preset (file, upload or ROS import) is unreadable or invalid.

    `str(err)` is one line: `<source>: <key path>: <rule>` (the key path is left out when the
    problem is the whole file). The parts are kept as `source`, `key` and `rule`.
    """

    def __init__(self, source: str, rule: str, key: str | None = None) -> None:
        self.source = _one_line(source)
        self.key = None if key is None else _one_line(key)
        self.rule = _one_line(rule)
        where = f"{self.source}: {self.key}: " if self.key else f"{self.source}: "
        super().__init__(where + self.rule)


#: What `str.splitlines` breaks a line at, besides \r and \n.
_OTHER_LINE_BREAKS_IN_MESSAGES = re.compile("[\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029]")


def _one_line(text: str) -> str:
    """`text` as one line UTF-8 can encode: line breaks escaped (`\\n`, `\\u2028`), and so are
    surrogates (`\\udcff`: a file name's undecodable byte, a key's lone `\\ud800` escape)."""
    text = text.replace("\r", "\\r").replace("\n", "\\n")
    text = _OTHER_LINE_BREAKS_IN_MESSAGES.sub(
        lambda m: m[0].encode("unicode_escape").decode("ascii"), text
    )
    return text.encode("utf-8", "backslashreplace").decode("utf-8")


# ----------------------------------------------------------------------------------------------
# Regression entries


_COMPARISON_RE = re.compile(
    r"\s*(>=|<=|==|>|<)\s*([-+]?(?:inf|(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?))\s*"
)

Comparison = Literal["==", ">=", "<=", ">", "<"]


@dataclass(frozen=True)
class Expectation:
    """What a regression entry expects of one metric.

    In a file, a number or a bool means equality (`collisions: 0`, `reached_goal: true`); a
    string is a comparison with a number: `">=1.0"`, `"<= 30"`, `"<5"`, `">0"`, `"==inf"`.

    `check(value)` compares as floats, so an infinite metric satisfies a bound that infinity
    satisfies: `min_ttc_s: ">=1.0"` passes when nothing ever approached (τ = +inf), and
    `time_to_goal_s: "<=30"` fails when the goal was never reached (+inf). A missing (None) or
    NaN value fails every expectation.
    """

    op: Comparison
    bound: float | int | bool

    def check(self, value: Any) -> bool:
        """Whether `value` (a metric of a run) meets this expectation."""
        if value is None:
            return False
        if isinstance(self.bound, bool):
            return isinstance(value, bool | int) and bool(value) is self.bound
        try:
            number = float(value)
        except (TypeError, ValueError):
            return False
        if math.isnan(number):
            return False
        bound = float(self.bound)
        return {
            "==": number == bound,
            ">=": number >= bound,
            "<=": number <= bound,
            ">": number > bound,
            "<": number < bound,
        }[self.op]

    def to_yaml(self) -> bool | int | float | str:
        """The value as written in a preset file (equality as a bare value)."""
        if self.op == "==" and math.isfinite(float(self.bound)):
            return self.bound
        return f"{self.op}{_number_text(float(self.bound))}"

    def __str__(self) -> str:
        value = self.to_yaml()
        if isinstance(value, bool):
            return "true" if value else "false"
        return str(value)


def _number_text(number: float) -> str:
    text = repr(number)
    return text[:-2] if text.endswith(".0") else text


@dataclass(frozen=True)
class RegressionEntry:
    """One headless run a preset must keep passing.

    Attributes:
        scenario: one of `sim2d.SCENARIOS`.
        seed: the world's seed, >= 0.
        agents: agent count for scenarios that take one (None: the scenario's default).
        duration_s: stop after this much simulated time (None: until done).
        expect: metric name (a key of `EXPECTABLE_METRICS`) → Expectation, in file order.
    """

    scenario: str
    seed: int
    agents: int | None = None
    duration_s: float | None = None
    expect: Mapping[str, Expectation] = dataclasses.field(
        default_factory=lambda: types.MappingProxyType({})
    )

    def label(self) -> str:
        """`head_on seed 0` (plus the agent count when set)."""
        agents = f" agents {self.agents}" if self.agents is not None else ""
        return f"{self.scenario} seed {self.seed}{agents}"


@dataclass(frozen=True)
class Preset:
    """A named parameter set with what it must keep achieving.

    Attributes:
        name: matches `NAME_PATTERN`; the file stem it is saved under.
        description: what it was tuned for, and how.
        params: the parameter snapshot.
        regression: the runs `isp-studio check` replays.
        source: where it came from (a file path, `<upload>`, the ROS files), for messages only.
    """

    name: str
    description: str = ""
    params: Params = dataclasses.field(default_factory=Params)
    regression: tuple[RegressionEntry, ...] = ()
    source: str = ""


@dataclass(frozen=True)
class Change:
    """One parameter that differs: dotted `path`, `old` value (in a) and `new` value (in b)."""

    path: str
    old: Any
    new: Any


# ----------------------------------------------------------------------------------------------
# The schema, derived from the declarations


def _leaf_type(section: type, field: dataclasses.Field[Any]) -> Any:
    """`Annotated[float | int | Literal[...], Meta(bounds, help)]` for one declared leaf."""
    spec = field.metadata["spec"]
    description = f"{spec.help} [{spec.unit}]" if spec.unit else spec.help
    if spec.choices is not None:
        return Annotated[Literal[spec.choices], msgspec.Meta(description=description)]  # type: ignore[valid-type]
    kind = field_kind(section, field.name)
    if kind is bool:
        return Annotated[bool, msgspec.Meta(description=description)]
    bounds: dict[str, float] = {}
    if spec.lo is not None:
        bounds["gt" if spec.lo_open else "ge"] = kind(spec.lo)
    if spec.hi is not None:
        bounds["lt" if spec.hi_open else "le"] = kind(spec.hi)
    return Annotated[kind, msgspec.Meta(description=description, **bounds)]


def _section_struct(section: type, name: str) -> type[msgspec.Struct]:
    """A msgspec Struct mirroring a params section: every field optional, unknown keys refused."""
    fields: list[tuple[str, Any, Any]] = []
    for field in dataclasses.fields(section):
        if "spec" in field.metadata:
            fields.append((field.name, _leaf_type(section, field), field.default))
        else:
            child = _section_struct(field.default_factory, f"{name}.{field.name}")  # type: ignore[arg-type]
            fields.append((field.name, child, msgspec.field(default_factory=child)))
    struct_name = "".join(part.title().replace("_", "") for part in name.split(".")) + "Section"
    return msgspec.defstruct(struct_name, fields, kw_only=True, forbid_unknown_fields=True)


def _build_schema() -> tuple[type[msgspec.Struct], type[msgspec.Struct]]:
    sections = {f.name: f.default_factory for f in dataclasses.fields(Params)}
    expectation = bool | int | float | str
    expect = msgspec.defstruct(
        "Expect",
        [(metric, expectation, msgspec.UNSET) for metric in EXPECTABLE_METRICS],
        kw_only=True,
        forbid_unknown_fields=True,
    )
    entry = msgspec.defstruct(
        "RegressionEntryFile",
        [
            ("scenario", str),
            ("seed", Annotated[int, msgspec.Meta(ge=0)]),
            ("agents", Annotated[int, msgspec.Meta(ge=0)] | None, None),
            ("duration_s", Annotated[float, msgspec.Meta(gt=0)] | None, None),
            ("expect", expect, msgspec.field(default_factory=expect)),
        ],
        kw_only=True,
        forbid_unknown_fields=True,
    )
    fields: list[tuple[str, Any, Any]] = [
        ("schema_version", Literal[SCHEMA_VERSION], msgspec.NODEFAULT),
        ("name", Annotated[str, msgspec.Meta(pattern=f"^{NAME_PATTERN}$")] | None, None),
        ("description", str, ""),
    ]
    for name in SECTION_NAMES:
        struct = _section_struct(sections[name], name)  # type: ignore[arg-type]
        fields.append((name, struct, msgspec.field(default_factory=struct)))
    fields.append(("regression", list[entry], msgspec.field(default_factory=list)))  # type: ignore[valid-type]
    preset_file = msgspec.defstruct("PresetFile", fields, kw_only=True, forbid_unknown_fields=True)
    version = msgspec.defstruct("PresetVersion", [("schema_version", Literal[SCHEMA_VERSION])])
    return preset_file, version


# Immutable types, built once from the declarations.
_PresetFile, _VersionOnly = _build_schema()


def preset_json_schema() -> dict[str, Any]:
    """JSON Schema of a preset file (for editors, e.g. yaml-language-server), from msgspec."""
    return msgspec.json.schema(_PresetFile)


# ----------------------------------------------------------------------------------------------
# YAML


class _Refused(yaml.YAMLError):
    """A YAML construct a preset may not use (alias, duplicate key); carries the line."""

    def __init__(self, mark: yaml.Mark | None, message: str) -> None:
        super().__init__(message)
        self.mark = mark
        self.message = message


class _StrictLoader(yaml.SafeLoader):
    """`yaml.SafeLoader` that also refuses aliases and duplicate keys.

    Aliases are refused because a preset never needs them and because they let a tiny file
    expand into a huge structure ("billion laughs"); duplicate keys because PyYAML would keep
    the last one silently.
    """

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.check_event(yaml.AliasEvent):
            raise _Refused(self.peek_event().start_mark, "YAML aliases are not allowed")
        return super().compose_node(parent, index)

    def construct_mapping(self, node: Any, deep: bool = False) -> Any:
        seen: set[Any] = set()
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                continue
            key = self.construct_object(key_node, deep=True)
            try:
                duplicate = key in seen
            except TypeError:  # unhashable: the base class explains it
                continue
            if duplicate:
                raise _Refused(key_node.start_mark, f"duplicate key {key!r}")
            seen.add(key)
        return super().construct_mapping(node, deep)


# YAML 1.2 floats: also `1e-3` and `1E5` (YAML 1.1 needs a dot: PyYAML reads `1e-3` as a string).
_YAML12_FLOAT = re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)$")
_StrictLoader.add_implicit_resolver("tag:yaml.org,2002:float", _YAML12_FLOAT, list("-+0123456789"))


def _parse_yaml(data: str | bytes, source: str) -> Any:
    """Bytes or text → the YAML document as plain Python values; PresetError on any problem."""
    if isinstance(data, str):
        data = data.encode("utf-8", errors="surrogatepass")
    if len(data) > MAX_PRESET_BYTES:
        raise PresetError(
            source, f"file is {len(data)} bytes, over the size limit of {MAX_PRESET_BYTES} bytes"
        )
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        line = data.count(b"\n", 0, err.start) + 1
        byte = data[err.start]
        raise PresetError(
            source, f"line {line}: not valid UTF-8 ({err.reason} 0x{byte:02x} at byte {err.start})"
        ) from None
    loader: _StrictLoader | None = None
    try:
        loader = _StrictLoader(text)  # a SafeLoader subclass: safe (its reader checks the text)
        return loader.get_single_data()
    except _Refused as err:
        raise PresetError(source, f"{_line(err.mark)}{err.message}") from None
    except yaml.constructor.ConstructorError as err:
        problem = err.problem or str(err)
        match = re.search(r"for the tag '([^']*)'", problem)
        if match:
            tag = match.group(1).replace("tag:yaml.org,2002:", "!!")
            rule = f"{_line(err.problem_mark)}YAML tag not allowed: {tag}"
            raise PresetError(source, rule) from None
        raise PresetError(source, f"{_line(err.problem_mark)}malformed YAML: {problem}") from None
    except yaml.MarkedYAMLError as err:
        mark = err.problem_mark or err.context_mark
        problem = err.problem or err.context or "unreadable"
        raise PresetError(source, f"{_line(mark)}malformed YAML: {problem}") from None
    except yaml.reader.ReaderError as err:
        line = text.count("\n", 0, err.position) + 1
        raise PresetError(
            source, f"line {line}: malformed YAML: character {chr(err.character)!r} not allowed"
        ) from None
    except yaml.YAMLError as err:
        raise PresetError(source, f"malformed YAML: {err}") from None
    except RecursionError:
        raise PresetError(source, "malformed YAML: nested too deeply") from None
    except Exception as err:
        if isinstance(err, ValueError) and str(err).startswith("chr() arg"):
            # The scanner's chr() of a `\\U` escape beyond the last character, U+10FFFF.
            mark = loader.get_mark() if loader is not None else None
            rule = "malformed YAML: an escape beyond U+10FFFF, the last Unicode character"
            raise PresetError(source, f"{_line(mark)}{rule}") from None
        # PyYAML's scalar constructors raise plain ValueError, KeyError, ... for an explicit
        # tag on a value that does not fit it (`!!float fast`, `!!bool maybe`, `!!int 1.5`).
        raise PresetError(
            source, f"malformed YAML: a tagged value does not fit its tag ({err!r})"
        ) from None
    finally:
        if loader is not None:
            loader.dispose()


def _line(mark: Any) -> str:
    return f"line {mark.line + 1}: " if mark is not None else ""


def _read_file(path: Path, source: str) -> bytes:
    try:
        with open(path, "rb") as file:
            data = file.read(MAX_PRESET_BYTES + 1)
    except OSError as err:
        raise PresetError(source, f"cannot read: {err.strerror or err}") from None
    if len(data) > MAX_PRESET_BYTES:
        raise PresetError(source, f"file is over the size limit of {MAX_PRESET_BYTES} bytes")
    return data


# ----------------------------------------------------------------------------------------------
# Validation: msgspec errors → one line naming the key path and the rule


_NOUNS = {
    "float": "a number",
    "int": "an integer",
    "str": "a string",
    "bool": "true or false",
    "object": "a mapping",
    "array": "a list",
    "null": "null",
    "bool | int | float | str": "a number, true/false or a comparison such as '>=1.0'",
}


def _describe(value: Any) -> str:
    """How a raw YAML value is shown after 'got'."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, dict):
        return "a mapping"
    if isinstance(value, list):
        return "a list"
    if isinstance(value, int | float | str):
        return repr(value)
    return f"{type(value).__name__} {str(value)!r}"


def _split_path(path: str) -> list[str | int]:
    """`$.regression[0].seed` → ['regression', 0, 'seed']."""
    parts: list[str | int] = []
    for name, index in re.findall(r"\.([^.\[]+)|\[(\d+)\]", path):
        parts.append(int(index) if index else name)
    return parts


def _join_path(parts: Sequence[str | int]) -> str:
    text = ""
    for part in parts:
        text += f"[{part}]" if isinstance(part, int) else (f".{part}" if text else part)
    return text


def _lookup(data: Any, parts: Sequence[str | int]) -> tuple[bool, Any]:
    for part in parts:
        try:
            data = data[part]
        except (KeyError, IndexError, TypeError):
            return False, None
    return True, data


def _type_at(struct: Any, parts: Sequence[str | int]) -> Any:
    """The msgspec field type found at a path, or None."""
    node: Any = struct
    for part in parts:
        node = _strip(node)
        if isinstance(part, int):
            args = getattr(node, "__args__", ())
            node = args[0] if args else None
        elif isinstance(node, type) and issubclass(node, msgspec.Struct):
            types_by_name = {f.name: f.type for f in msgspec.structs.fields(node)}
            node = types_by_name.get(part)
        else:
            return None
        if node is None:
            return None
    return _strip(node)


def _strip(tp: Any) -> Any:
    """Remove `Annotated` and `| None` wrappers."""
    while True:
        if getattr(tp, "__metadata__", None) is not None:
            tp = tp.__origin__
            continue
        args = getattr(tp, "__args__", ())
        if type(None) in args and len(args) == 2:
            tp = next(arg for arg in args if arg is not type(None))
            continue
        return tp


def _field_names(struct: Any, parts: Sequence[str | int]) -> list[str]:
    node = _type_at(struct, parts)
    if isinstance(node, type) and issubclass(node, msgspec.Struct):
        return [f.name for f in msgspec.structs.fields(node)]
    return []


def _choices(struct: Any, parts: Sequence[str | int]) -> str:
    """`one of min, mean` (or just `1`) for the Literal type at a path."""
    choices = typing.get_args(_type_at(struct, parts))
    if len(choices) == 1:  # schema_version
        return str(choices[0])
    return "one of " + ", ".join(str(choice) for choice in choices)


def _translate(err: msgspec.ValidationError, raw: Any, struct: Any) -> tuple[str, str]:
    """A msgspec ValidationError → (dotted key path, rule with the offending value)."""
    message = str(err)
    key_match = re.search(r" - at `key` in `(\$[^`]*)`$", message)
    at_match = re.search(r" - at `(\$[^`]*)`$", message)
    if key_match:
        parts = _split_path(key_match.group(1))
        return _join_path(parts) or "(top level)", "keys must be strings"
    parts = _split_path(at_match.group(1)) if at_match else []
    rule = message[: at_match.start()] if at_match else message
    found, value = _lookup(raw, parts)
    got = f", got {_describe(value)}" if found else ""

    if m := re.fullmatch(r"Object contains unknown field `(.*)`", rule):
        unknown = m.group(1)
        names = _field_names(struct, parts)
        hint = difflib.get_close_matches(unknown, names, n=1)
        if not parts:
            what = "unknown section" if unknown not in names else "unknown key"
            extra = f"did you mean {hint[0]}?" if hint else f"expected one of {', '.join(names)}"
            return unknown, f"{what} ({extra})"
        extra = f" (did you mean {hint[0]}?)" if hint else f" (known: {', '.join(names)})"
        return _join_path([*parts, unknown]), f"unknown key{extra}"
    if m := re.fullmatch(r"Object missing required field `(.*)`", rule):
        return _join_path([*parts, m.group(1)]), "required"
    if m := re.fullmatch(r"Expected `([^`]*)`, got `([^`]*)`", rule):
        if typing.get_origin(_type_at(struct, parts)) is Literal:
            return _join_path(parts), f"must be {_choices(struct, parts)}{got}"
        return _join_path(parts), f"expected {_NOUNS.get(m.group(1), m.group(1))}{got}"
    if m := re.fullmatch(r"Expected `(?:float|int)` (>=|>|<=|<) (\S+)", rule):
        if isinstance(value, float) and not math.isfinite(value):
            return _join_path(parts), f"must be finite{got}"
        return _join_path(parts), f"must be {m.group(1)} {float(m.group(2)):g}{got}"
    if m := re.fullmatch(r"Expected `str` matching regex '(.*)'", rule):
        return _join_path(parts), f"must match {NAME_PATTERN} (letters, digits, _ and -){got}"
    if rule.startswith("Invalid enum value"):
        return _join_path(parts), f"must be {_choices(struct, parts)}{got}"
    return _join_path(parts) or "(top level)", rule[:1].lower() + rule[1:] + got


def _non_finite(data: Any, parts: tuple[str | int, ...] = ()) -> Iterator[tuple[str, float]]:
    """Every NaN or ±inf float in a YAML document, with its path."""
    if isinstance(data, float) and not math.isfinite(data):
        yield _join_path(parts), data
    elif isinstance(data, dict):
        for key, value in data.items():
            yield from _non_finite(value, (*parts, str(key)))
    elif isinstance(data, list):
        for index, value in enumerate(data):
            yield from _non_finite(value, (*parts, index))


_SURROGATE_PAIR = re.compile("[\ud800-\udbff][\udc00-\udfff]")
_SURROGATE = re.compile("[\ud800-\udfff]")


def _join_pair(match: re.Match[str]) -> str:
    high, low = match[0]
    return chr(0x10000 + (ord(high) - 0xD800) * 0x400 + ord(low) - 0xDC00)


def _valid_text(data: Any, source: str, parts: tuple[str | int, ...] = ()) -> Any:
    """`data` with every string in it, keys included, made text that UTF-8 can encode.

    YAML's `\\u` escapes can write surrogates (U+D800 to U+DFFF), which are no characters:
    msgspec, viser's messages and a terminal cannot encode them. A high and a low surrogate
    in a row (`"\\ud83d\\ude00"`, as JSON writes a character beyond U+FFFF) are joined into
    that character; a lone one is a PresetError naming the key.
    """
    if isinstance(data, str):
        if not _SURROGATE.search(data):
            return data
        text = _SURROGATE_PAIR.sub(_join_pair, data)
        if lone := _SURROGATE.search(text):
            raise PresetError(
                source,
                f"not valid text: \\u{ord(lone[0]):04x} is half of a UTF-16 surrogate pair, not a "
                "character (write the character itself)",
                _join_path(parts) or "(top level)",
            )
        return text
    if isinstance(data, Mapping):
        valid: dict[Any, Any] = {}
        for key, value in data.items():
            if isinstance(key, str):
                key = _valid_text(key, source, (*parts, key))
                if key in valid:  # `"\\ud83d\\ude00"` next to the character itself
                    raise PresetError(source, f"duplicate key {key!r}", _join_path((*parts, key)))
            valid[key] = _valid_text(value, source, (*parts, str(key)))
        return valid
    if isinstance(data, list):
        return [_valid_text(value, source, (*parts, index)) for index, value in enumerate(data)]
    return data


def _convert(raw: Any, struct: Any, source: str) -> Any:
    try:
        return msgspec.convert(raw, struct, strict=True)
    except msgspec.ValidationError as err:
        key, rule = _translate(err, raw, struct)
        raise PresetError(source, rule, key) from None


def _scenario_names() -> tuple[str, ...]:
    # Imported here so that presets without a regression block need no simulator (pymunk).
    from . import sim2d

    return tuple(sim2d.SCENARIOS)


def _expectation(metric: str, value: Any, source: str, key: str) -> Expectation:
    kind = EXPECTABLE_METRICS[metric]
    if kind is bool:
        if not isinstance(value, bool):
            raise PresetError(source, f"expected true or false, got {_describe(value)}", key)
        return Expectation("==", value)
    if isinstance(value, bool):
        raise PresetError(
            source,
            f"expected a number or a comparison such as '>=1.0', got {_describe(value)}",
            key,
        )
    if isinstance(value, int | float):
        return Expectation("==", value)
    match = _COMPARISON_RE.fullmatch(value)
    if not match:
        raise PresetError(
            source, f"expected a number or a comparison such as '>=1.0', got {value!r}", key
        )
    op, number = match.groups()
    return Expectation(op, float(number))  # type: ignore[arg-type]


def _regression(entries: list[Any], source: str) -> tuple[RegressionEntry, ...]:
    if not entries:
        return ()
    scenarios = _scenario_names()
    result = []
    for index, entry in enumerate(entries):
        prefix = f"regression[{index}]"
        if entry.scenario not in scenarios:
            raise PresetError(
                source,
                f"must be one of {', '.join(scenarios)}, got {entry.scenario!r}",
                f"{prefix}.scenario",
            )
        expect = {
            metric: _expectation(metric, value, source, f"{prefix}.expect.{metric}")
            for metric, value in msgspec.structs.asdict(entry.expect).items()
            if value is not msgspec.UNSET
        }
        if not expect:
            raise PresetError(
                source, "expects nothing (name at least one metric)", f"{prefix}.expect"
            )
        duration = None if entry.duration_s is None else float(entry.duration_s)
        result.append(
            RegressionEntry(
                scenario=entry.scenario,
                seed=entry.seed,
                agents=entry.agents,
                duration_s=duration,
                expect=types.MappingProxyType(expect),
            )
        )
    return tuple(result)


def _params(sections: Mapping[str, Any], source: str) -> Params:
    try:
        return from_nested(dict(sections))
    except ParamError as err:
        raise PresetError(source, err.message, err.path) from None


def _preset_from_data(raw: Any, source: str, default_name: str) -> Preset:
    if raw is None:
        raise PresetError(source, "file is empty (a preset needs at least 'schema_version: 1')")
    if not isinstance(raw, dict):
        raise PresetError(source, f"expected a mapping at the top level, got {_describe(raw)}")
    raw = _valid_text(raw, source)
    if "schema_version" not in raw:
        raise PresetError(
            source,
            f"required (this version of isp-studio reads schema {SCHEMA_VERSION})",
            "schema_version",
        )
    _convert({"schema_version": raw["schema_version"]}, _VersionOnly, source)
    for key, value in _non_finite(raw):
        raise PresetError(source, f"must be finite, got {value!r}", key)
    decoded = _convert(raw, _PresetFile, source)
    sections = {name: msgspec.to_builtins(getattr(decoded, name)) for name in SECTION_NAMES}
    return Preset(
        name=decoded.name if decoded.name is not None else default_name,
        description=decoded.description,
        params=_params(sections, source),
        regression=_regression(decoded.regression, source),
        source=_one_line(source),  # for messages: printable (a file name may not be UTF-8)
    )


# ----------------------------------------------------------------------------------------------
# Public API: names, loading, dumping, saving


def check_name(name: Any, source: str = "preset name") -> str:
    """Return `name` if it fullmatches `NAME_PATTERN`; raise PresetError otherwise."""
    if not isinstance(name, str) or not _NAME_RE.fullmatch(name):
        raise PresetError(
            source, f"must match {NAME_PATTERN} (letters, digits, _ and -), got {name!r}", "name"
        )
    return name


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


def _default_name(stem: str) -> str:
    return stem if _NAME_RE.fullmatch(stem) else "untitled"


class _FlowDict(dict):  # type: ignore[type-arg]
    """A mapping dumped in flow style (`{a: 1}`)."""


class _Block(str):
    """A string dumped as a literal block (`|`) when it spans lines (and YAML allows it)."""


class _Dumper(yaml.SafeDumper):
    """SafeDumper that writes `_FlowDict` in flow style and `_Block` as a literal block.

    It resolves plain scalars as the loader does (the YAML 1.2 floats below), so a string the
    loader would read as a number (a preset named `0E0`) is written quoted.
    """


# Line breaks YAML folds or normalises inside block and plain scalars (NEL, LS, PS, CR): a
# string holding one is written double-quoted, where they are escaped and read back exactly.
_OTHER_LINE_BREAKS = re.compile("[\r\x85\u2028\u2029]")


def _block_style(text: str) -> str | None:
    if _OTHER_LINE_BREAKS.search(text):
        return '"'
    return "|" if "\n" in text else None


_Dumper.add_implicit_resolver("tag:yaml.org,2002:float", _YAML12_FLOAT, list("-+0123456789"))
_Dumper.add_representer(
    _Block,
    lambda dumper, data: dumper.represent_scalar(
        "tag:yaml.org,2002:str", str(data), style=_block_style(data)
    ),
)


_Dumper.add_representer(
    _FlowDict,
    lambda dumper, data: dumper.represent_mapping(
        "tag:yaml.org,2002:map", data.items(), flow_style=True
    ),
)


def dump_preset(preset: Preset) -> str:
    """The preset as a schema-v1 YAML document: a full snapshot.

    Order: schema_version, name, description, the six sections in declaration order with every
    key written, regression last (one flow-style line per entry). Floats are written with
    `repr`, so `preset_from_text(dump_preset(p))` gives back exactly `p.params`.
    """
    head = {
        "schema_version": SCHEMA_VERSION,
        "name": preset.name,
        "description": _Block(preset.description),
    }
    sections = preset.params.to_dict()
    body = {name: sections[name] for name in SECTION_NAMES}
    entries = []
    for entry in preset.regression:
        item: dict[str, Any] = {"scenario": entry.scenario, "seed": entry.seed}
        if entry.agents is not None:
            item["agents"] = entry.agents
        if entry.duration_s is not None:
            item["duration_s"] = entry.duration_s
        item["expect"] = {metric: exp.to_yaml() for metric, exp in entry.expect.items()}
        entries.append(_FlowDict(item))
    options: dict[str, Any] = {
        "Dumper": _Dumper,
        "sort_keys": False,
        "allow_unicode": True,
        "width": 100,
        "default_flow_style": False,
    }
    text = yaml.dump(head, **options) + yaml.dump(body, **options)
    if entries:  # one line per entry, however long
        text += yaml.dump({"regression": entries}, **{**options, "width": math.inf})
    else:
        text += "regression: []\n"
    return text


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


def format_value(value: object) -> str:
    """A parameter value as a diff shows it: floats exactly (the shortest text that reads back
    as the same float, `.0` dropped), so two different values never print alike."""
    if isinstance(value, float) and math.isfinite(value):
        text = repr(value)
        return text[:-2] if text.endswith(".0") else text
    return str(value)


def diff_params(a: Params, b: Params) -> list[Change]:
    """The leaves whose values differ between `a` and `b`, in declaration order."""
    return [
        Change(path, old, new)
        for (path, old), (_, new) in zip(iter_leaves(a), iter_leaves(b), strict=True)
        if old != new or type(old) is not type(new)
    ]


# ----------------------------------------------------------------------------------------------
# Import of the reference implementation's ROS parameter files

_SHAPE_KEYS = ("translation", "range_min", "range_max", "alpha", "beta")

#: ISP field parameter file: top-level key → section.
ROS_FIELD_SECTIONS: Mapping[str, str] = types.MappingProxyType(
    {"hard_constraint_transform": "hard", "soft_constraint_transform": "soft"}
)

#: Controller parameter file: the key under which the controller's parameters live.
ROS_CONTROLLER_ROOT = "isp_controller_params"

#: Controller parameters: dotted ROS key (below ROS_CONTROLLER_ROOT) → dotted parameter path.
#: The reference gives the erosion kernel's width and the horizon as fractions of the image, as
#: this project does; the kernel's height is the band height.
ROS_CONTROLLER_KEYS: Mapping[str, str] = types.MappingProxyType(
    {
        "K_P": "control.k_p",
        "K_D": "control.k_d",
        "potential_inertia": "control.inertia",
        "erosion_kernel.width": "control.erosion_width_frac",
        "erosion_kernel.height": "control.band_height_frac",
        "erosion_kernel.horizon": "control.horizon_frac",
        "yaw_decay.left": "control.yaw_decay_left",
        "yaw_decay.right": "control.yaw_decay_right",
        "guidance_gains.yaw": "control.guidance_gain",
        "guidance_gains.control_set": "control.control_set_gain",
        **{f"shape_parameters.{key}": f"control.accel_shape.{key}" for key in _SHAPE_KEYS},
    }
)


def _flatten(data: Mapping[Any, Any], prefix: str = "") -> Iterator[tuple[str, Any]]:
    for key, value in data.items():
        path = f"{prefix}{key}"
        if isinstance(value, dict) and value:
            yield from _flatten(value, path + ".")
        else:
            yield path, value


def _nest(flat: Mapping[str, Any]) -> dict[str, Any]:
    nested: dict[str, Any] = {}
    for path, value in flat.items():
        node = nested
        *parents, leaf = path.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return nested


def import_ros(
    field_params: Mapping[str, Any],
    controller_params: Mapping[str, Any],
    *,
    name: str,
    description: str | None = None,
    field_source: str = "<ISP field parameters>",
    controller_source: str = "<controller parameters>",
) -> tuple[Preset, list[str]]:
    """Convert the reference ROS implementation's parameter files into a preset.

    `field_params` (the ISP field file) has `hard_constraint_transform` and/or
    `soft_constraint_transform`, each with `translation, range_min, range_max, alpha, beta`
    (→ sections `hard` and `soft`). `controller_params` has `isp_controller_params`, mapped by
    `ROS_CONTROLLER_KEYS`. Parameters not named there keep their declared defaults.

    Returns:
        The preset (no regression block) and the ROS keys that were not imported, as dotted
        keys: keys with no counterpart (`isp_controller_params.steering_gain`), and keys whose
        value the declarations refuse, followed by the rule in parentheses
        (`isp_controller_params.K_P (control.k_p: must be >= 0, got -1.0)`).

    Raises:
        PresetError: for a structural problem, naming the file: a file that is not a mapping, a
            field file with neither transform, a controller file without
            `isp_controller_params`, a transform that is not a mapping; or an invalid `name`.
    """
    check_name(name, "import-ros")
    for data, source in ((field_params, field_source), (controller_params, controller_source)):
        if not isinstance(data, Mapping):
            raise PresetError(source, f"expected a mapping at the top level, got {_describe(data)}")
    if not any(key in field_params for key in ROS_FIELD_SECTIONS):
        raise PresetError(
            field_source,
            "not an ISP field parameter file (it has neither "
            + " nor ".join(ROS_FIELD_SECTIONS)
            + ")",
        )
    if not isinstance(controller_params.get(ROS_CONTROLLER_ROOT), Mapping):
        raise PresetError(
            controller_source, f"not a controller parameter file (no {ROS_CONTROLLER_ROOT} mapping)"
        )
    # Their keys end up in the list of keys not imported, which is printed.
    field_params = _valid_text(field_params, field_source)
    controller_params = _valid_text(controller_params, controller_source)

    mapped: dict[str, tuple[str, Any]] = {}  # parameter path → (ROS key, value)
    unmapped: list[str] = []
    for key, value in field_params.items():
        section = ROS_FIELD_SECTIONS.get(key)
        if section is None:
            unmapped.extend(ros_key for ros_key, _ in _flatten({key: value}))
            continue
        if not isinstance(value, Mapping):
            raise PresetError(field_source, f"expected a mapping, got {_describe(value)}", key)
        for sub, sub_value in _flatten(value):
            if sub in _SHAPE_KEYS:
                mapped[f"{section}.{sub}"] = (f"{key}.{sub}", sub_value)
            else:
                unmapped.append(f"{key}.{sub}")
    for key, value in controller_params.items():
        if key != ROS_CONTROLLER_ROOT:
            unmapped.extend(ros_key for ros_key, _ in _flatten({key: value}))
    for sub, value in _flatten(controller_params[ROS_CONTROLLER_ROOT]):
        path = ROS_CONTROLLER_KEYS.get(sub)
        if path is None:
            unmapped.append(f"{ROS_CONTROLLER_ROOT}.{sub}")
        else:
            mapped[path] = (f"{ROS_CONTROLLER_ROOT}.{sub}", value)

    source = f"{field_source} + {controller_source}"
    # Each value alone against its declaration (through the same msgspec schema as a preset
    # file), then all together for the cross-field rules. A refused value keeps its default and
    # is reported with the rule.
    accepted: dict[str, Any] = {}
    for path, (ros_key, value) in mapped.items():
        try:
            alone = {"schema_version": SCHEMA_VERSION, **_nest({path: value})}
            _preset_from_data(alone, source, name)
        except PresetError as err:
            unmapped.append(f"{ros_key} ({err.key}: {err.rule})")
            continue
        accepted[path] = value
    while True:
        try:
            params = _params(_nest(accepted), source)
            break
        except PresetError as err:
            # A broken cross-field rule (range_min > range_max): drop the imported value named
            # by the error, or else the last imported value of the same section.
            key = err.key or ""
            parent = key.rpartition(".")[0]
            culprits = (
                [key]
                if key in accepted
                else [path for path in accepted if path.rpartition(".")[0] == parent][-1:]
            )
            if not culprits:
                raise
            unmapped.append(f"{mapped[culprits[0]][0]} ({err.key}: {err.rule})")
            del accepted[culprits[0]]
    text = description or "Imported from the reference implementation's ROS parameter files."
    return Preset(name=name, description=text, params=params, source=_one_line(source)), unmapped


def import_ros_files(
    field_path: str | os.PathLike[str],
    controller_path: str | os.PathLike[str],
    *,
    name: str,
) -> tuple[Preset, list[str]]:
    """`import_ros` on the two files, read like presets (safe YAML, UTF-8, size limit).

    Raises:
        PresetError: naming the file, for an unreadable or malformed file or a structural
            problem (see `import_ros`).
    """
    field_source, controller_source = _display(Path(field_path)), _display(Path(controller_path))
    field_raw = _parse_yaml(_read_file(Path(field_path), field_source), field_source)
    controller_raw = _parse_yaml(
        _read_file(Path(controller_path), controller_source), controller_source
    )
    return import_ros(
        field_raw,
        controller_raw,
        name=name,
        # The names as messages show them: a file name need not be valid text (its
        # undecodable bytes are surrogates), and the description is saved and shown.
        description=f"Imported from the reference ROS parameter files {_one_line(field_source)} "
        f"and {_one_line(controller_source)}.",
        field_source=field_source,
        controller_source=controller_source,
    )
