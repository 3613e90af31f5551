"""The preset file's schema, derived from the parameter declarations, and validation: msgspec
errors translated into one line naming the key path and the rule."""

from __future__ import annotations

import dataclasses
import difflib
import math
import re
import types
import typing
from collections.abc import Iterator, Mapping, Sequence
from typing import Annotated, Any, Literal

import msgspec

from ..isp.params import (
    SECTION_NAMES,
    ParamError,
    Params,
    field_kind,
    from_nested,
)
from .model import (
    COMPARISON_RE,
    EXPECTABLE_METRICS,
    NAME_PATTERN,
    SCHEMA_VERSION,
    Expectation,
    Preset,
    PresetError,
    RegressionEntry,
    one_line,
)


def _leaf_type(section: type, field: dataclasses.Field[Any]) -> Any:
    """`Annotated[float | int | Literal[...], Meta(bounds, help)]` for one declared leaf."""
    spec = field.metadata["spec"]
    description = f"{spec.help} [{spec.unit}]" if spec.unit else spec.help
    if spec.choices is not None:
        return Annotated[Literal[spec.choices], msgspec.Meta(description=description)]  # type: ignore[valid-type]
    kind = field_kind(section, field.name)
    if kind is bool:
        return Annotated[bool, msgspec.Meta(description=description)]
    # The same bounds that `check_value` tests, as msgspec's keywords (ge, gt, le, lt).
    bounds = {op: kind(limit) for op, limit in spec.bounds()}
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


def describe_value(value: Any) -> str:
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
    got = f", got {describe_value(value)}" if found else ""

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


def valid_text(data: Any, source: str, parts: tuple[str | int, ...] = ()) -> Any:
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
                key = valid_text(key, source, (*parts, key))
                if key in valid:  # `"\\ud83d\\ude00"` next to the character itself
                    raise PresetError(source, f"duplicate key {key!r}", _join_path((*parts, key)))
            valid[key] = valid_text(value, source, (*parts, str(key)))
        return valid
    if isinstance(data, list):
        return [valid_text(value, source, (*parts, index)) for index, value in enumerate(data)]
    return data


def _convert(raw: Any, struct: Any, source: str) -> Any:
    try:
        return msgspec.convert(raw, struct, strict=True)
    except msgspec.ValidationError as err:
        key, rule = _translate(err, raw, struct)
        raise PresetError(source, rule, key) from None


def _scenario_names() -> tuple[str, ...]:
    # Imported here so that presets without a regression block need no simulator (pymunk).
    from .. import sim2d

    return tuple(sim2d.SCENARIOS)


def _expectation(metric: str, value: Any, source: str, key: str) -> Expectation:
    kind = EXPECTABLE_METRICS[metric]
    if kind is bool:
        if not isinstance(value, bool):
            raise PresetError(source, f"expected true or false, got {describe_value(value)}", key)
        return Expectation("==", value)
    if isinstance(value, bool):
        raise PresetError(
            source,
            f"expected a number or a comparison such as '>=1.0', got {describe_value(value)}",
            key,
        )
    if isinstance(value, int | float):
        return Expectation("==", value)
    match = COMPARISON_RE.fullmatch(value)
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


def params_from_sections(sections: Mapping[str, Any], source: str) -> Params:
    try:
        return from_nested(dict(sections))
    except ParamError as err:
        raise PresetError(source, err.message, err.path) from None


def preset_from_data(raw: Any, source: str, default_name: str) -> Preset:
    if raw is None:
        raise PresetError(source, "file is empty (a preset needs at least 'schema_version: 1')")
    if not isinstance(raw, dict):
        raise PresetError(source, f"expected a mapping at the top level, got {describe_value(raw)}")
    raw = valid_text(raw, source)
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
        params=params_from_sections(sections, source),
        regression=_regression(decoded.regression, source),
        source=one_line(source),  # for messages: printable (a file name may not be UTF-8)
    )
