"""The hardened YAML loader (safe, no aliases, no duplicate keys, YAML 1.2 floats, size limit)
and the dumper of full-snapshot preset files."""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

import yaml

from ..isp.params import (
    SECTION_NAMES,
)
from .model import MAX_PRESET_BYTES, SCHEMA_VERSION, Preset, PresetError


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


def parse_yaml(data: str | bytes, source: str) -> Any:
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


def read_preset_file(path: Path, source: str) -> bytes:
    try:
        with open(path, "rb") as file:
            data = file.read(MAX_PRESET_BYTES + 1)
    except OSError as err:
        raise PresetError(source, f"cannot read: {err.strerror or err}") from None
    if len(data) > MAX_PRESET_BYTES:
        raise PresetError(source, f"file is over the size limit of {MAX_PRESET_BYTES} bytes")
    return data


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
