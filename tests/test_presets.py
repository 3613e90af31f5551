"""Preset files: validation errors, round trips, atomic saves, names, diff and ROS import."""

from __future__ import annotations

import dataclasses
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
import types
from pathlib import Path
from typing import Literal

import pytest
import yaml
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st

from isp_studio import preset as presets
from isp_studio.isp.params import (
    ParamError,
    Params,
    declarations,
    from_flat,
    iter_leaves,
)
from isp_studio.isp.transforms import ShapeParams
from isp_studio.preset import (
    EXPECTABLE_METRICS,
    MAX_PRESET_BYTES,
    Change,
    Expectation,
    Preset,
    PresetError,
    RegressionEntry,
    check_name,
    diff_params,
    dump_preset,
    import_ros,
    import_ros_files,
    list_presets,
    load_preset,
    preset_from_text,
    resolve_preset,
    save_preset,
    store,
)

ROS_DIR = Path(__file__).parent / "data" / "ros"
ROS_FIELD = ROS_DIR / "isp_field_params.yaml"
ROS_CONTROLLER = ROS_DIR / "controller_params.yaml"


def scenarios() -> tuple[str, ...]:
    from isp_studio import sim2d

    return tuple(sim2d.SCENARIOS)


# ----------------------------------------------------------------------------------------------
# Strategies drawn from the declarations


def leaf_values(leaf) -> st.SearchStrategy:
    spec = leaf.spec
    if spec.choices is not None:
        return st.sampled_from(spec.choices)
    if leaf.kind is bool:
        return st.booleans()
    if leaf.kind is int:
        return st.integers(int(spec.lo), int(spec.hi))
    return st.floats(
        min_value=spec.lo,
        max_value=spec.hi,
        exclude_min=spec.lo_open,
        exclude_max=spec.hi_open,
        allow_nan=False,
        allow_infinity=False,
    )


@st.composite
def valid_params(draw) -> Params:
    flat = {leaf.path: draw(leaf_values(leaf)) for leaf in declarations()}
    for path in list(flat):
        if path.endswith(".range_min"):
            other = path.removesuffix("range_min") + "range_max"
            flat[path], flat[other] = sorted((flat[path], flat[other]))
    try:
        return from_flat(flat)
    except ParamError:  # a cross-field rule this strategy does not know about
        assume(False)
        raise


@st.composite
def expectations(draw, metric: str) -> Expectation:
    if EXPECTABLE_METRICS[metric] is bool:
        return Expectation("==", draw(st.booleans()))
    op = draw(st.sampled_from(["==", ">=", "<=", ">", "<"]))
    if op == "==":
        return Expectation("==", draw(st.integers(0, 10**6)))
    bound = draw(st.floats(allow_nan=False) | st.integers(-(10**6), 10**6).map(float))
    return Expectation(op, bound)


@st.composite
def regression_entries(draw) -> RegressionEntry:
    metrics = draw(
        st.lists(st.sampled_from(sorted(EXPECTABLE_METRICS)), min_size=1, max_size=4, unique=True)
    )
    return RegressionEntry(
        scenario=draw(st.sampled_from(scenarios())),
        seed=draw(st.integers(0, 2**31)),
        agents=draw(st.none() | st.integers(0, 50)),
        duration_s=draw(st.none() | st.floats(min_value=0.01, max_value=1e4)),
        expect=types.MappingProxyType({m: draw(expectations(m)) for m in metrics}),
    )


@st.composite
def valid_presets(draw) -> Preset:
    return Preset(
        name=draw(st.from_regex(r"\A[A-Za-z0-9_-]{1,64}\Z")),
        description=draw(st.text(max_size=200)),
        params=draw(valid_params()),
        regression=tuple(draw(st.lists(regression_entries(), max_size=3))),
    )


def write(path: Path, text: str | bytes) -> Path:
    if isinstance(text, str):
        text = text.encode("utf-8")
    path.write_bytes(text)
    return path


# ----------------------------------------------------------------------------------------------
# Round trips


def test_a_file_with_only_the_schema_version_is_the_default_preset(tmp_path: Path) -> None:
    preset = load_preset(str(write(tmp_path / "minimal.yaml", "schema_version: 1\n")))
    assert preset.params == Params()
    assert preset.name == "minimal"  # the file stem when the file names none
    assert preset.description == ""
    assert preset.regression == ()


@settings(max_examples=60, deadline=None)
@given(valid_presets())
# Found by this property: a name the loader reads as a YAML 1.2 float was written unquoted,
# and NEL, LS, PS and CR in a description were folded by the block style.
@example(Preset(name="0E0"))
@example(Preset(name="1_0e-5", description="a\x85b"))
@example(Preset(name="x", description="one\ntwo\u2028three\u2029four\r\n"))
def test_dump_then_load_gives_back_the_same_preset(preset: Preset) -> None:
    loaded = preset_from_text(dump_preset(preset), "<test>")
    assert loaded == dataclasses.replace(preset, source="<test>")
    # Exactly, bit for bit, not just ==: -0.0 and 0.0 compare equal.
    assert [repr(v) for _, v in iter_leaves(loaded.params)] == [
        repr(v) for _, v in iter_leaves(preset.params)
    ]


@settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(preset=valid_presets())
def test_save_then_load_gives_back_the_same_params(tmp_path: Path, preset: Preset) -> None:
    path = save_preset(preset, tmp_path, overwrite=True)
    assert path == tmp_path / f"{preset.name}.yaml"
    loaded = load_preset(preset.name, tmp_path)
    assert loaded.params == preset.params
    assert loaded.regression == preset.regression
    assert loaded.description == preset.description


def test_dump_is_a_full_snapshot_in_declaration_order() -> None:
    text = dump_preset(Preset(name="x"))
    document = yaml.safe_load(text)
    assert list(document) == [
        "schema_version", "name", "description",
        "hard", "soft", "control", "perception", "camera", "vehicle", "regression",
    ]  # fmt: skip
    assert document["schema_version"] == 1
    written = [
        path for path, _ in _leaves({k: v for k, v in document.items() if k in Params().to_dict()})
    ]
    assert written == [leaf.path for leaf in declarations()]


def _leaves(node: dict, prefix: str = ""):
    for key, value in node.items():
        if isinstance(value, dict):
            yield from _leaves(value, f"{prefix}{key}.")
        else:
            yield f"{prefix}{key}", value


def test_dump_writes_one_line_per_regression_entry_and_multiline_descriptions_as_blocks() -> None:
    entry = RegressionEntry(
        "head_on",
        3,
        expect=types.MappingProxyType(
            {"collisions": Expectation("==", 0), "min_ttc_s": Expectation(">=", 1.0)}
        ),
    )
    text = dump_preset(Preset(name="x", description="line one\nline two", regression=(entry,)))
    assert "- {scenario: head_on, seed: 3, expect: {collisions: 0, min_ttc_s: '>=1'}}\n" in text
    assert "description: |-\n  line one\n  line two\n" in text


def test_yaml_1_2_exponent_floats_are_numbers(tmp_path: Path) -> None:
    preset = preset_from_text("schema_version: 1\nhard: {alpha: 1e-3, beta: 2E0}\n", "x.yaml")
    assert preset.params.hard.alpha == 0.001
    assert preset.params.hard.beta == 2.0


def test_integers_are_accepted_for_float_parameters() -> None:
    preset = preset_from_text("schema_version: 1\nhard: {alpha: 3}\n", "x.yaml")
    assert preset.params.hard.alpha == 3.0
    assert type(preset.params.hard.alpha) is float


# ----------------------------------------------------------------------------------------------
# Every kind of bad file gives its own message: file, key path and rule, on one line.

BAD_FILES = {
    "malformed_yaml": (
        "schema_version: 1\nhard: {alpha: 1}\n  beta: 3\n",
        ["line 3: malformed YAML"],
    ),
    "unclosed_flow": ("schema_version: 1\nhard: {alpha: [1,\n", ["malformed YAML"]),
    "unknown_key": ("schema_version: 1\ncontrol: {kp: 1.0}\n", ["control.kp: unknown key", "k_p"]),
    "unknown_nested_key": (
        "schema_version: 1\ncontrol:\n  accel_shape: {alfa: 1.0}\n",
        ["control.accel_shape.alfa: unknown key"],
    ),
    "unknown_section": (
        "schema_version: 1\ncontrl: {k_p: 1.0}\n",
        ["contrl: unknown section", "control"],
    ),
    "wrong_type": (
        "schema_version: 1\ncontrol: {k_p: fast}\n",
        ["control.k_p: expected a number, got 'fast'"],
    ),
    "bool_for_number": (
        "schema_version: 1\nhard: {alpha: true}\n",
        ["hard.alpha: expected a number, got true"],
    ),
    "float_for_integer": (
        "schema_version: 1\ncamera: {width_px: 320.5}\n",
        ["camera.width_px: expected an integer, got 320.5"],
    ),
    "section_not_mapping": (
        "schema_version: 1\nhard: [1, 2]\n",
        ["hard: expected a mapping, got a list"],
    ),
    "bad_choice": (
        "schema_version: 1\ncontrol: {band_reduce: max}\n",
        ["control.band_reduce: must be one of min, mean, got 'max'"],
    ),
    "nan": ("schema_version: 1\nhard: {alpha: .nan}\n", ["hard.alpha: must be finite, got nan"]),
    "inf": (
        "schema_version: 1\nsoft: {range_max: .inf}\n",
        ["soft.range_max: must be finite, got inf"],
    ),
    "minus_inf": (
        "schema_version: 1\ncontrol: {k_d: -.inf}\n",
        ["control.k_d: must be finite, got -inf"],
    ),
    "out_of_range_open": (
        "schema_version: 1\nhard: {alpha: -1}\n",
        ["hard.alpha: must be > 0, got -1"],
    ),
    "out_of_range_closed": (
        "schema_version: 1\ncontrol: {horizon_frac: 1.5}\n",
        ["control.horizon_frac: must be <= 1, got 1.5"],
    ),
    "out_of_range_int": (
        "schema_version: 1\nperception: {window_frames: 1}\n",
        ["perception.window_frames: must be >= 2, got 1"],
    ),
    "reversed_range": (
        "schema_version: 1\nhard: {range_min: 2.0, range_max: 1.0}\n",
        ["hard.range_min: must be <= range_max (1), got 2"],
    ),
    "reversed_nested_range": (
        "schema_version: 1\ncontrol:\n  accel_shape: {range_min: 0.0, range_max: 0.0}\n"
        "soft: {range_min: 10, range_max: -10}\n",
        ["soft.range_min: must be <= range_max"],
    ),
    "missing_schema_version": ("hard: {alpha: 1.0}\n", ["schema_version: required", "schema 1"]),
    "wrong_schema_version": ("schema_version: 2\n", ["schema_version: must be 1, got 2"]),
    "string_schema_version": (
        "schema_version: '1'\n",
        ["schema_version: must be 1, got '1'"],
    ),
    "empty_file": ("", ["file is empty"]),
    "only_comments": ("# nothing here\n", ["file is empty"]),
    "top_level_list": (
        "- schema_version: 1\n",
        ["expected a mapping at the top level, got a list"],
    ),
    "top_level_scalar": ("default\n", ["expected a mapping at the top level, got 'default'"]),
    "invalid_utf8": (
        b"schema_version: 1\ndescription: caf\xe9\n",
        ["line 2: not valid UTF-8", "0xe9 at byte 34"],
    ),
    "python_tag": (
        "schema_version: 1\nhard: !!python/object/apply:os.getcwd []\n",
        ["line 2: YAML tag not allowed: !!python/object/apply:os.getcwd"],
    ),
    "custom_tag": ("schema_version: 1\nname: !shout x\n", ["YAML tag not allowed: !shout"]),
    "duplicate_key": (
        "schema_version: 1\nhard:\n  alpha: 1.0\n  alpha: 2.0\n",
        ["line 4: duplicate key 'alpha'"],
    ),
    "duplicate_section": (
        "schema_version: 1\nhard: {}\nhard: {}\n",
        ["line 3: duplicate key 'hard'"],
    ),
    "alias": (
        "schema_version: 1\nhard: &shape {alpha: 2.0}\nsoft: *shape\n",
        ["line 3: YAML aliases are not allowed"],
    ),
    "nul_character": ("schema_version: 1\nname: a\x00b\n", ["line 2: malformed YAML", "'\\x00'"]),
    "bad_name": ("schema_version: 1\nname: ../etc\n", ["name: must match", "'../etc'"]),
    "non_string_key": ("schema_version: 1\nhard: {1: 2.0}\n", ["hard: keys must be strings"]),
    "two_documents": ("schema_version: 1\n---\nschema_version: 1\n", ["malformed YAML"]),
    "too_deep": ("[" * 50_000, ["nested too deeply"]),
    "unknown_scenario": (
        "schema_version: 1\nregression:\n  - {scenario: moon, seed: 0, expect: {collisions: 0}}\n",
        ["regression[0].scenario: must be one of", "got 'moon'"],
    ),
    "unknown_metric": (
        "schema_version: 1\nregression:\n  - {scenario: head_on, seed: 0, expect: {crashes: 0}}\n",
        ["regression[0].expect.crashes: unknown key"],
    ),
    "bad_comparison": (
        "schema_version: 1\nregression:\n"
        "  - {scenario: head_on, seed: 0, expect: {min_ttc_s: 'at least 1'}}\n",
        ["regression[0].expect.min_ttc_s: expected a number or a comparison", "'at least 1'"],
    ),
    "number_for_bool_metric": (
        "schema_version: 1\nregression:\n"
        "  - {scenario: head_on, seed: 0, expect: {reached_goal: 1}}\n",
        ["regression[0].expect.reached_goal: expected true or false, got 1"],
    ),
    "bool_for_number_metric": (
        "schema_version: 1\nregression:\n"
        "  - {scenario: head_on, seed: 0, expect: {collisions: false}}\n",
        ["regression[0].expect.collisions: expected a number", "got false"],
    ),
    "negative_seed": (
        "schema_version: 1\nregression:\n  - {scenario: head_on, seed: -1, expect: {frames: 1}}\n",
        ["regression[0].seed: must be >= 0, got -1"],
    ),
    "missing_seed": (
        "schema_version: 1\nregression:\n  - {scenario: head_on, expect: {frames: 1}}\n",
        ["regression[0].seed: required"],
    ),
    "empty_expect": (
        "schema_version: 1\nregression:\n  - {scenario: head_on, seed: 0}\n",
        ["regression[0].expect: expects nothing"],
    ),
    "nan_duration": (
        "schema_version: 1\nregression:\n"
        "  - {scenario: head_on, seed: 0, duration_s: .nan, expect: {frames: 1}}\n",
        ["regression[0].duration_s: must be finite"],
    ),
    "regression_not_list": (
        "schema_version: 1\nregression: {scenario: head_on}\n",
        ["regression: expected a list, got a mapping"],
    ),
}


@pytest.mark.parametrize(("content", "expected"), BAD_FILES.values(), ids=BAD_FILES.keys())
def test_a_bad_file_gives_its_specific_error(
    tmp_path: Path, content: str | bytes, expected: list[str]
) -> None:
    path = write(tmp_path / "bad-preset.yaml", content)
    with pytest.raises(PresetError) as info:
        load_preset(str(path))
    message = str(info.value)
    assert message.startswith(f"{path}: ") or message.startswith(f"{path.name}: "), message
    for part in expected:
        assert part in message
    assert "\n" not in message
    assert "Traceback" not in message


@pytest.mark.parametrize(
    "leaf",
    [leaf for leaf in declarations() if leaf.spec.hi is not None],
    ids=lambda leaf: leaf.path,
)
def test_every_bounded_parameter_refuses_values_out_of_its_bounds(leaf) -> None:
    *sections, key = leaf.path.split(".")
    for value, rule in ((leaf.spec.hi + 1, "<"), (leaf.spec.lo - 1, ">")):
        body = f"{key}: {value}"
        for section in reversed(sections):
            body = f"{section}: {{{body}}}"
        with pytest.raises(PresetError, match=rf"x\.yaml: {leaf.path}: must be {rule}"):
            preset_from_text(f"schema_version: 1\n{body}\n", "x.yaml")


@pytest.mark.parametrize("leaf", declarations(), ids=lambda leaf: leaf.path)
def test_every_parameter_refuses_a_wrong_type_and_nan(leaf) -> None:
    nested = {}
    node = nested
    *sections, key = leaf.path.split(".")
    for section in sections:
        node = node.setdefault(section, {})
    node[key] = [1]
    text = yaml.safe_dump({"schema_version": 1, **nested})
    expected = "must be one of" if leaf.spec.choices else "expected"
    with pytest.raises(PresetError, match=rf"^x\.yaml: {leaf.path}: {expected}"):
        preset_from_text(text, "x.yaml")
    if leaf.kind is float:
        node[key] = math.nan
        with pytest.raises(PresetError, match=rf"^x\.yaml: {leaf.path}: must be finite, got nan"):
            preset_from_text(yaml.safe_dump({"schema_version": 1, **nested}), "x.yaml")


def _leaf_value(leaf, draw_float: float, draw_int: int, pick: int):
    """A value of any type for `leaf`: the leaf's choices, a number near its bounds, a bool."""
    candidates = [draw_float, draw_int, bool(pick % 2), "min", *(leaf.spec.choices or ())]
    for _op, limit in leaf.spec.bounds():
        candidates += [limit, limit + draw_float * 1e-9, int(limit) + pick % 3 - 1]
    return candidates[pick % len(candidates)]


@settings(max_examples=400, deadline=None)
@given(
    leaf=st.sampled_from(declarations()),
    draw_float=st.floats(-2000.0, 2000.0),
    draw_int=st.integers(-2000, 2000),
    pick=st.integers(0, 1000),
)
def test_check_value_and_the_preset_schema_accept_the_same_values(
    leaf, draw_float: float, draw_int: int, pick: int
) -> None:
    """Both validators derive from one declaration (`Spec.bounds`, the closed choices, the
    field's type): a finite value passes `check_value` exactly when msgspec accepts it."""
    import msgspec

    from isp_studio.isp.params import check_value
    from isp_studio.preset.schema import _leaf_type

    value = _leaf_value(leaf, draw_float, draw_int, pick)
    *sections, key = leaf.path.split(".")
    section = type(Params())
    for name in sections:
        section = next(f.default_factory for f in dataclasses.fields(section) if f.name == name)
    field = next(f for f in dataclasses.fields(section) if f.name == key)
    try:
        check_value(leaf.path, value, leaf.spec, leaf.kind)
        by_params = True
    except ParamError:
        by_params = False
    try:
        msgspec.convert(value, _leaf_type(section, field), strict=True)
        by_schema = True
    except msgspec.ValidationError:
        by_schema = False
    # msgspec (strict) takes an int for a float field, as check_value does.
    assert by_params == by_schema, (leaf.path, value)


def test_closed_choices_are_the_literal_types_they_are_annotated_with() -> None:
    import typing

    from isp_studio.isp import params

    hints = {
        name: typing.get_type_hints(cls)
        for name, cls in (
            ("control", params.ControlParams),
            ("perception", params.PerceptionParams),
        )
    }
    choices = {leaf.path: leaf.spec.choices for leaf in declarations() if leaf.spec.choices}
    assert set(choices) == {
        "control.band_reduce",
        "control.course_cap",
        "control.erosion_edge",
        "perception.estimator",
        "perception.first_seen",
    }
    for path, values in choices.items():
        section, key = path.split(".")
        assert typing.get_args(hints[section][key]) == values


def test_a_closed_choice_whose_choices_differ_from_its_literal_is_refused() -> None:
    from isp_studio.isp import params

    @dataclasses.dataclass(frozen=True)
    class Mismatched:
        how: Literal["a", "b"] = params.param("a", params.Spec("x", choices=("a", "c")))

    with pytest.raises(TypeError, match=r"Mismatched\.how: Spec\.choices must be choices_of"):
        params.field_kind(Mismatched, "how")


def test_a_python_object_tag_is_refused_and_nothing_is_executed(tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    path = write(
        tmp_path / "evil.yaml",
        f'schema_version: 1\nname: !!python/object/apply:os.system ["touch {marker}"]\n',
    )
    with pytest.raises(PresetError, match=r"evil\.yaml: line 2: YAML tag not allowed"):
        load_preset(str(path))
    document_tag = write(
        tmp_path / "evil2.yaml", f'!!python/object/apply:os.system ["touch {marker}"]\n'
    )
    with pytest.raises(PresetError, match=r"evil2\.yaml: line 1: YAML tag not allowed"):
        load_preset(str(document_tag))
    assert not marker.exists()


def test_a_file_over_the_size_limit_is_refused_unread(tmp_path: Path) -> None:
    path = write(tmp_path / "huge.yaml", "schema_version: 1\n" + "#" * MAX_PRESET_BYTES)
    with pytest.raises(PresetError, match=r"huge\.yaml: .*size limit"):
        load_preset(str(path))
    with pytest.raises(PresetError, match=r"<upload>: .*size limit"):
        preset_from_text(path.read_bytes())


def test_an_upload_is_named_in_its_errors() -> None:
    with pytest.raises(PresetError, match=r"^<upload>: hard\.alpha: must be > 0, got 0$"):
        preset_from_text(b"schema_version: 1\nhard: {alpha: 0}\n")
    assert preset_from_text(b"schema_version: 1\n").name == "untitled"


def test_preset_error_keeps_its_parts() -> None:
    with pytest.raises(PresetError) as info:
        preset_from_text("schema_version: 1\nhard: {alpha: 0}\n", "x.yaml")
    assert (info.value.source, info.value.key) == ("x.yaml", "hard.alpha")
    assert info.value.rule == "must be > 0, got 0"
    assert isinstance(info.value, ValueError)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300) | st.text(max_size=300))
def test_any_input_either_loads_or_gives_one_line_preset_error(data: bytes | str) -> None:
    try:
        preset_from_text(data, "fuzz.yaml")
    except PresetError as err:
        assert str(err).startswith("fuzz.yaml: ")
        assert "\n" not in str(err)


_KEYS = st.sampled_from(
    ["schema_version", "name", "hard", "soft", "control", "accel_shape", "alpha", "range_min",
     "range_max", "k_p", "band_reduce", "regression", "scenario", "seed", "expect", "collisions",
     "window_frames", "x"]
)  # fmt: skip
_SCALARS = (
    st.none() | st.booleans() | st.integers(-5, 5) | st.floats() | st.sampled_from(["min", "1"])
)


@settings(max_examples=300, deadline=None)
@given(
    st.recursive(
        _SCALARS,
        lambda children: (
            st.lists(children, max_size=3) | st.dictionaries(_KEYS, children, max_size=4)
        ),
        max_leaves=12,
    )
)
def test_any_yaml_document_either_loads_or_gives_one_line_preset_error(document) -> None:
    if isinstance(document, dict):
        document = {"schema_version": 1, **document}
    try:
        preset_from_text(yaml.safe_dump(document), "fuzz.yaml")
    except PresetError as err:
        assert str(err).startswith("fuzz.yaml: ")
        assert "\n" not in str(err)


# ----------------------------------------------------------------------------------------------
# Text UTF-8 cannot encode: YAML's "\u" escapes can write surrogates (U+D800 to U+DFFF), which
# msgspec, viser's messages and stdout cannot encode; a file name can hold undecodable bytes.


def _printable_one_line(err: PresetError) -> str:
    text = str(err)
    text.encode("utf-8")  # raises if a surrogate got through
    assert len(text.splitlines()) == 1, text
    return text


def test_a_key_written_as_an_escaped_surrogate_pair_is_one_preset_error() -> None:
    # Found by test_fuzz: this escaped msgspec.convert as UnicodeEncodeError. The pair is read
    # as its character, as JSON does, and that key is unknown.
    with pytest.raises(PresetError) as info:
        preset_from_text('schema_version: 1\n"\\ud800\\udc00": []\n', "x.yaml")
    assert _printable_one_line(info.value).startswith("x.yaml: \U00010000: unknown section (")
    assert info.value.key == "\U00010000"


# Each string the loader hands to msgspec (keys at every level, names, choices, the schema
# version, scenarios, expectations) or keeps (the description): a lone surrogate used to raise
# UnicodeEncodeError from msgspec, or load and then break the studio's messages.
LONE_SURROGATES = [
    ('"\\ud800": []', "\\ud800"),
    ('hard: {"\\ud800": 1}', "hard.\\ud800"),
    ('hard: {alpha: 1, "x\\udfff": 1}', "hard.x\\udfff"),
    ('regression: [{scenario: head_on, seed: 0, "\\udc00": 1}]', "regression[0].\\udc00"),
    ('regression: [{scenario: head_on, seed: 0, expect: {"\\udc00": 1}}]',
     "regression[0].expect.\\udc00"),
    ('name: "a\\ud800"', "name"),
    ('description: "tuned \\ud83d for speed"', "description"),
    ('control: {band_reduce: "\\ud800"}', "control.band_reduce"),
    ('regression: [{scenario: "head_on\\ud800", seed: 0, expect: {collisions: 0}}]',
     "regression[0].scenario"),
    ('regression: [{scenario: head_on, seed: 0, expect: {min_ttc_s: ">=1\\ude00"}}]',
     "regression[0].expect.min_ttc_s"),
]  # fmt: skip


@pytest.mark.parametrize(("line", "key"), LONE_SURROGATES, ids=[k for _, k in LONE_SURROGATES])
def test_a_lone_surrogate_anywhere_is_one_preset_error_naming_the_key(line: str, key: str) -> None:
    with pytest.raises(PresetError) as info:
        preset_from_text(f"schema_version: 1\n{line}\n", "x.yaml")
    text = _printable_one_line(info.value)
    assert text.startswith(f"x.yaml: {key}: not valid text: \\u"), text
    assert "is half of a UTF-16 surrogate pair" in info.value.rule


def test_a_lone_surrogate_schema_version_is_one_preset_error() -> None:
    with pytest.raises(PresetError, match=r"^x\.yaml: schema_version: not valid text: \\ud800 "):
        preset_from_text('schema_version: "\\ud800"\n', "x.yaml")


def test_an_escaped_surrogate_pair_in_a_string_is_read_as_its_character(tmp_path: Path) -> None:
    preset = preset_from_text(
        'schema_version: 1\nname: smile\ndescription: "tuned \\ud83d\\ude00 for speed"\n'
    )
    assert preset.description == "tuned \U0001f600 for speed"
    path = save_preset(preset, tmp_path)
    assert load_preset(str(path)).description == preset.description


def test_a_key_equal_to_another_once_its_pair_is_joined_is_a_duplicate() -> None:
    with pytest.raises(PresetError, match=r"^x\.yaml: hard\.\U00010000: duplicate key "):
        preset_from_text(
            'schema_version: 1\nhard: {"\\ud800\\udc00": 1, "\U00010000": 2}\n', "x.yaml"
        )


def test_an_escape_beyond_the_last_character_is_a_yaml_error_with_its_line() -> None:
    # It used to be reported as "a tagged value does not fit its tag".
    with pytest.raises(PresetError, match=r"^x\.yaml: line 2: malformed YAML: an escape beyond U"):
        preset_from_text('schema_version: 1\ndescription: "\\U00110000"\n', "x.yaml")


def test_a_key_holding_a_line_separator_still_gives_one_line() -> None:
    # str.splitlines (and so a log or a terminal) also breaks at U+2028, U+0085, \x0c, ...
    for escape in ("\\L", "\\N", "\\P", "\\x0c", "\\x1c"):
        with pytest.raises(PresetError) as info:
            preset_from_text(f'schema_version: 1\n"a{escape}b": 1\n', "x.yaml")
        assert _printable_one_line(info.value).startswith("x.yaml: a\\"), str(info.value)


def test_a_file_name_that_is_not_utf8_is_shown_escaped(tmp_path: Path) -> None:
    name = os.fsdecode(b"tuned\xff.yaml")  # the undecodable byte becomes the surrogate \udcff
    path = write(tmp_path / name, "schema_version: 1\nhard: {alpha: 0}\n")
    with pytest.raises(PresetError) as info:
        load_preset(str(path))
    assert _printable_one_line(info.value).endswith(
        "tuned\\udcff.yaml: hard.alpha: must be > 0, got 0"
    )
    write(path, "schema_version: 1\n")
    loaded = load_preset(str(path))
    assert loaded.source.endswith("tuned\\udcff.yaml")  # for messages: printable
    assert loaded.name == "untitled"
    with pytest.raises(PresetError) as info:
        resolve_preset(str(tmp_path / os.fsdecode(b"gone\xfe.yaml")))
    assert _printable_one_line(info.value).endswith("gone\\udcfe.yaml: no such file")


def test_a_preset_with_a_lone_surrogate_is_not_saved(tmp_path: Path) -> None:
    # dump_preset escapes it, the file would load back refused: save refuses it first.
    with pytest.raises(PresetError) as info:
        save_preset(Preset(name="odd", description="a\ud800"), tmp_path)
    assert info.value.key == "description"
    _printable_one_line(info.value)
    assert list(tmp_path.iterdir()) == []


def test_ros_import_keys_are_valid_text_or_one_preset_error(tmp_path: Path) -> None:
    field, controller = _ros_files()
    # The keys not imported are printed by `isp-studio import-ros`: a lone surrogate there
    # used to come out in that list and fail the print.
    field["hard_constraint_transform"]["\ud800"] = 1
    with pytest.raises(PresetError) as info:
        import_ros(field, controller, name="x")
    assert _printable_one_line(info.value).startswith(
        "<ISP field parameters>: hard_constraint_transform.\\ud800: not valid text"
    )
    field, controller = _ros_files()
    controller["isp_controller_params"]["\ud83d\ude00"] = 1
    _, unmapped = import_ros(field, controller, name="x")
    assert "isp_controller_params.\U0001f600" in unmapped
    bad = write(tmp_path / "bad.yaml", 'isp_controller_params: {"\\udfff": 1}\n')
    with pytest.raises(PresetError, match=r"bad\.yaml: isp_controller_params\.\\udfff: not valid"):
        import_ros_files(ROS_FIELD, bad, name="x")


def test_ros_files_with_a_name_that_is_not_utf8_import_and_save(tmp_path: Path) -> None:
    controller = tmp_path / os.fsdecode(b"controller\xff.yaml")
    controller.write_bytes(ROS_CONTROLLER.read_bytes())
    preset, _ = import_ros_files(ROS_FIELD, controller, name="odd")
    assert "controller\\udcff.yaml" in preset.description
    preset.description.encode("utf-8")
    path = save_preset(preset, tmp_path)
    assert load_preset(str(path)).description == preset.description


# ----------------------------------------------------------------------------------------------
# Names and references


BAD_NAMES = ["a/b", "..", "../up", "two words", "a\x00b", "", "x" * 65, "naïve", "x.yaml", " x"]


@pytest.mark.parametrize("name", BAD_NAMES, ids=repr)
def test_a_bad_name_is_refused_and_nothing_is_written(tmp_path: Path, name: str) -> None:
    with pytest.raises(PresetError, match="name: must match"):
        check_name(name)
    with pytest.raises(PresetError, match="name: must match"):
        save_preset(Preset(name=name), tmp_path)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("name", ["default", "a", "x" * 64, "Agile_v2-b"])
def test_good_names_are_accepted(name: str) -> None:
    assert check_name(name) == name


def test_resolve_a_name_and_a_path(tmp_path: Path) -> None:
    save_preset(Preset(name="alpha"), tmp_path)
    assert resolve_preset("alpha", tmp_path) == tmp_path / "alpha.yaml"
    other = write(tmp_path / "elsewhere.yml", "schema_version: 1\n")
    assert resolve_preset(str(other), tmp_path) == other


def test_a_missing_name_lists_the_available_presets(tmp_path: Path) -> None:
    save_preset(Preset(name="beta"), tmp_path)
    save_preset(Preset(name="alpha"), tmp_path)
    with pytest.raises(
        PresetError, match=r"no preset named 'gamma' in .*\(available: alpha, beta\)"
    ):
        load_preset("gamma", tmp_path)
    with pytest.raises(PresetError, match=r"available: none"):
        load_preset("gamma", tmp_path / "nowhere")


@pytest.mark.parametrize("ref", ["", "a\x00b.yaml", "notes.txt", "missing/file.yaml"], ids=repr)
def test_bad_references_are_refused(tmp_path: Path, ref: str) -> None:
    with pytest.raises(PresetError):
        resolve_preset(ref, tmp_path)


def test_a_directory_named_like_a_preset_is_not_one(tmp_path: Path) -> None:
    (tmp_path / "dir.yaml").mkdir()
    with pytest.raises(PresetError, match="no such file"):
        resolve_preset(str(tmp_path / "dir.yaml"), tmp_path)
    assert list_presets(tmp_path) == []


def test_list_presets_ignores_temp_files_and_other_files(tmp_path: Path) -> None:
    save_preset(Preset(name="b"), tmp_path)
    save_preset(Preset(name="a"), tmp_path)
    write(tmp_path / ".a.x1y2.tmp", "partial")
    write(tmp_path / "README.md", "notes")
    write(tmp_path / "bad name.yaml", "schema_version: 1\n")
    assert list_presets(tmp_path) == ["a", "b"]


# ----------------------------------------------------------------------------------------------
# Saving: overwrite, atomicity


def test_overwrite_is_refused_without_the_flag(tmp_path: Path) -> None:
    first = Preset(name="mine", description="first")
    second = Preset(name="mine", description="second", params=Params().replace("control.k_p", 2.0))
    save_preset(first, tmp_path)
    with pytest.raises(PresetError, match=r"mine\.yaml: exists"):
        save_preset(second, tmp_path)
    assert load_preset("mine", tmp_path).description == "first"
    save_preset(second, tmp_path, overwrite=True)
    assert load_preset("mine", tmp_path).params.control.k_p == 2.0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine.yaml"]


def test_a_saved_file_is_readable_by_others_and_keeps_its_mode(tmp_path: Path) -> None:
    path = save_preset(Preset(name="m"), tmp_path)
    assert path.stat().st_mode & 0o777 == 0o644
    path.chmod(0o664)
    save_preset(Preset(name="m"), tmp_path, overwrite=True)
    assert path.stat().st_mode & 0o777 == 0o664


@pytest.mark.parametrize("failing", ["replace", "fsync", "write"])
@pytest.mark.parametrize("error", [OSError(28, "No space left on device"), KeyboardInterrupt()])
def test_an_interrupted_save_keeps_the_previous_version_and_leaves_no_temp_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, failing: str, error: BaseException
) -> None:
    old = Preset(name="p", description="old")
    save_preset(old, tmp_path)
    before = (tmp_path / "p.yaml").read_bytes()

    def fail(*args, **kwargs):
        raise error

    if failing == "write":
        real_fdopen = os.fdopen

        def fdopen(fd, *args, **kwargs):
            file = real_fdopen(fd, *args, **kwargs)
            file.write(b"schema_version: 1\nhard: {al")  # a partial write, then the failure
            file.write = fail
            return file

        monkeypatch.setattr(store.os, "fdopen", fdopen)
    else:
        monkeypatch.setattr(store.os, failing, fail)
    new = Preset(name="p", description="new", params=Params().replace("hard.alpha", 3.0))
    expected = PresetError if isinstance(error, OSError) else KeyboardInterrupt
    with pytest.raises(expected):
        save_preset(new, tmp_path, overwrite=True)
    monkeypatch.undo()
    assert (tmp_path / "p.yaml").read_bytes() == before
    assert load_preset("p", tmp_path).description == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.yaml"]


def test_a_failed_first_save_leaves_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def fail(*args, **kwargs):
        raise OSError(5, "Input/output error")

    monkeypatch.setattr(store.os, "fsync", fail)
    with pytest.raises(PresetError, match=r"new\.yaml: cannot save: Input/output error"):
        save_preset(Preset(name="new"), tmp_path)
    assert list(tmp_path.iterdir()) == []


_SAVE_LOOP = textwrap.dedent(
    """
    import sys
    from pathlib import Path
    from isp_studio.isp.params import Params
    from isp_studio.preset import Preset, save_preset

    folder = Path(sys.argv[1])
    versions = [
        Preset(name="victim", description="A" * 4000, params=Params().replace("control.k_p", 1.0)),
        Preset(name="victim", description="B" * 9000, params=Params().replace("control.k_p", 2.0)),
    ]
    i = 0
    while True:
        save_preset(versions[i % 2], folder, overwrite=True)
        i += 1
        if i == 3:
            (folder / "started").write_text("yes")
    """
)


def test_a_process_killed_while_saving_never_leaves_a_partial_preset(tmp_path: Path) -> None:
    script = tmp_path / "loop.py"
    script.write_text(_SAVE_LOOP)
    folder = tmp_path / "presets"
    folder.mkdir()
    seen = set()
    for delay_s in (0.05, 0.13, 0.31):
        (folder / "started").unlink(missing_ok=True)
        child = subprocess.Popen([sys.executable, str(script), str(folder)])
        try:
            deadline = time.monotonic() + 60
            while not (folder / "started").exists():
                assert child.poll() is None, "the save loop died"
                assert time.monotonic() < deadline
                time.sleep(0.01)
            # Read concurrently with the writer: every read sees a whole version.
            stop = time.monotonic() + delay_s
            while time.monotonic() < stop:
                seen.add(load_preset("victim", folder).params.control.k_p)
        finally:
            child.send_signal(signal.SIGKILL)
            child.wait()
        preset = load_preset("victim", folder)
        assert preset.params.control.k_p in (1.0, 2.0)
        assert preset.description in ("A" * 4000, "B" * 9000)
        assert {1.0: "A", 2.0: "B"}[preset.params.control.k_p] == preset.description[0]
        assert list_presets(folder) == ["victim"]
    assert seen <= {1.0, 2.0}


# ----------------------------------------------------------------------------------------------
# diff


def test_diff_lists_exactly_the_changed_keys() -> None:
    a = Params()
    b = a.replace("control.k_p", 2.5).replace("control.accel_shape.alpha", 1.5)
    b = b.replace("control.band_reduce", "mean").replace("camera.width_px", 320)
    assert diff_params(a, b) == [
        Change("control.k_p", 1.0, 2.5),
        Change("control.band_reduce", "min", "mean"),
        Change("control.accel_shape.alpha", a.control.accel_shape.alpha, 1.5),
        Change("camera.width_px", 640, 320),
    ]
    assert diff_params(a, a) == []
    assert diff_params(b, a)[0] == Change("control.k_p", 2.5, 1.0)


@settings(max_examples=30, deadline=None)
@given(valid_params(), valid_params())
def test_diff_is_empty_exactly_when_the_params_are_equal(a: Params, b: Params) -> None:
    changes = diff_params(a, b)
    assert (changes == []) == (a == b)
    flat_a, flat_b = a.flat(), b.flat()
    assert [c.path for c in changes] == [p for p in flat_a if flat_a[p] != flat_b[p]]


# ----------------------------------------------------------------------------------------------
# Regression entries and expectations


def test_a_regression_block_is_read_in_order() -> None:
    preset = preset_from_text(
        "schema_version: 1\nregression:\n"
        "  - {scenario: head_on, seed: 0, expect: {collisions: 0, min_ttc_s: '>= 1.0'}}\n"
        "  - scenario: crowd\n    seed: 4\n    agents: 12\n    duration_s: 20\n"
        "    expect: {reached_goal: true, time_to_goal_s: '<30'}\n",
        "x.yaml",
    )
    first, second = preset.regression
    assert (first.scenario, first.seed, first.agents, first.duration_s) == (
        "head_on",
        0,
        None,
        None,
    )
    assert dict(first.expect) == {
        "collisions": Expectation("==", 0), "min_ttc_s": Expectation(">=", 1.0)
    }  # fmt: skip
    assert (second.scenario, second.seed, second.agents, second.duration_s) == (
        "crowd",
        4,
        12,
        20.0,
    )
    assert list(second.expect) == ["reached_goal", "time_to_goal_s"]
    assert str(second.expect["time_to_goal_s"]) == "<30"


@pytest.mark.parametrize(
    ("expectation", "value", "passed"),
    [
        (Expectation("==", 0), 0, True),
        (Expectation("==", 0), 1, False),
        (Expectation("==", True), True, True),
        (Expectation("==", True), False, False),
        (Expectation("==", False), False, True),
        (Expectation(">=", 1.0), math.inf, True),  # nothing ever approached: τ = +inf passes
        (Expectation(">=", 1.0), 1.0, True),
        (Expectation(">=", 1.0), 0.99, False),
        (Expectation(">", 1.0), 1.0, False),
        (Expectation("<=", 30.0), math.inf, False),  # the goal was never reached
        (Expectation("<", 5.0), 4.0, True),
        (Expectation("==", math.inf), math.inf, True),
        (Expectation(">=", 1.0), None, False),
        (Expectation(">=", 1.0), math.nan, False),
        (Expectation("<=", 1.0), math.nan, False),
    ],
)
def test_expectation_check(expectation: Expectation, value, passed: bool) -> None:
    assert expectation.check(value) is passed


@pytest.mark.parametrize(
    ("text", "op", "bound"),
    [(">=1.0", ">=", 1.0), ("<= 30", "<=", 30.0), ("<5", "<", 5.0), (">0", ">", 0.0),
     (" >= -2.5e-1 ", ">=", -0.25), ("==inf", "==", math.inf), ("<.5", "<", 0.5)],
)  # fmt: skip
def test_comparison_strings(text: str, op: str, bound: float) -> None:
    preset = preset_from_text(
        f"schema_version: 1\nregression:\n  - {{scenario: head_on, seed: 0, "
        f"expect: {{min_ttc_s: '{text}'}}}}\n",
        "x.yaml",
    )
    assert preset.regression[0].expect["min_ttc_s"] == Expectation(op, bound)


def test_expectable_metrics_are_numeric_or_bool_metric_keys_of_the_runtime() -> None:
    from isp_studio.runtime import METRIC_KEYS

    assert set(EXPECTABLE_METRICS) <= set(METRIC_KEYS)
    assert set(METRIC_KEYS) - set(EXPECTABLE_METRICS) == {"scenario", "preset", "seed", "agents"}


def test_json_schema_is_derived_from_the_declarations() -> None:
    schema = presets.preset_json_schema()
    text = repr(schema)
    for leaf in declarations():
        assert f"'{leaf.path.rsplit('.', 1)[-1]}'" in text
    assert "schema_version" in text


# ----------------------------------------------------------------------------------------------
# ROS import


def test_import_of_the_reference_ros_files_gives_a_preset_that_loads(tmp_path: Path) -> None:
    preset, unmapped = import_ros_files(ROS_FIELD, ROS_CONTROLLER, name="reference")
    assert unmapped == ["isp_controller_params.steering_gain"]
    params = preset.params
    assert params.hard.shape() == ShapeParams(
        translation=0.0, range_min=0.0, range_max=1.5, alpha=1.0, beta=1.0
    )
    assert (params.soft.range_min, params.soft.range_max, params.soft.alpha) == (0.0, 1.0, 1.0)
    control = params.control
    assert (control.k_p, control.k_d, control.inertia) == (1.0, 0.0, 0.1)
    assert (control.erosion_width_frac, control.band_height_frac, control.horizon_frac) == (
        0.1, 0.05, 0.75
    )  # fmt: skip
    assert (control.yaw_decay_left, control.yaw_decay_right) == (0.995, 0.995)
    assert (control.guidance_gain, control.control_set_gain) == (1.0, 1.0)
    assert control.accel_shape.translation == -2.0
    assert params.camera == Params().camera  # not in the ROS files: the defaults
    assert "isp_field_params.yaml" in preset.description
    path = save_preset(preset, tmp_path)
    loaded = load_preset("reference", tmp_path)
    assert loaded.params == preset.params
    assert loaded.name == "reference" and path.name == "reference.yaml"


def _ros_files() -> tuple[dict, dict]:
    return yaml.safe_load(ROS_FIELD.read_text()), yaml.safe_load(ROS_CONTROLLER.read_text())


def test_import_reports_values_the_declarations_refuse_and_keeps_the_defaults() -> None:
    field, controller = _ros_files()
    controller["isp_controller_params"]["K_P"] = -1.0
    controller["isp_controller_params"]["yaw_decay"]["left"] = math.nan
    controller["isp_controller_params"]["erosion_kernel"]["depth"] = 3
    field["hard_constraint_transform"]["range_max"] = -5.0  # below the default range_min 0
    field["soft_constraint_transform"]["alpha"] = "steep"
    field["camera"] = {"fx": 500}
    preset, unmapped = import_ros(field, controller, name="partial")
    assert preset.params.control.k_p == Params().control.k_p
    assert preset.params.control.yaw_decay_left == Params().control.yaw_decay_left
    assert preset.params.hard.range_max == Params().hard.range_max
    assert preset.params.soft.alpha == Params().soft.alpha
    assert preset.params.control.k_d == 0.0  # the valid values still come through
    assert set(unmapped) == {
        "camera.fx",
        "soft_constraint_transform.alpha (soft.alpha: expected a number, got 'steep')",
        "isp_controller_params.K_P (control.k_p: must be >= 0, got -1.0)",
        "isp_controller_params.yaw_decay.left (control.yaw_decay_left: must be finite, got nan)",
        "isp_controller_params.erosion_kernel.depth",
        "isp_controller_params.steering_gain",
        "hard_constraint_transform.range_max (hard.range_min: must be <= range_max (-5), got 0)",
    }


@pytest.mark.parametrize(
    ("field", "controller", "message"),
    [
        ({"hard_constraint_transform": 3}, {"isp_controller_params": {}},
         "<ISP field parameters>: hard_constraint_transform: expected a mapping, got 3"),
        ({"other": 1}, {"isp_controller_params": {}}, "not an ISP field parameter file"),
        ({"hard_constraint_transform": {}}, {"controller": {}},
         "<controller parameters>: not a controller parameter file"),
        ([1], {"isp_controller_params": {}}, "expected a mapping at the top level, got a list"),
    ],
)  # fmt: skip
def test_import_refuses_structural_problems(field, controller, message: str) -> None:
    with pytest.raises(PresetError, match=message.replace("(", r"\(").replace(")", r"\)")):
        import_ros(field, controller, name="x")


def test_import_refuses_swapped_files_and_bad_names(tmp_path: Path) -> None:
    with pytest.raises(PresetError, match=r"controller_params\.yaml: not an ISP field parameter"):
        import_ros_files(ROS_CONTROLLER, ROS_FIELD, name="x")
    with pytest.raises(PresetError, match="name: must match"):
        import_ros_files(ROS_FIELD, ROS_CONTROLLER, name="../x")
    bad = write(tmp_path / "bad.yaml", "isp_controller_params: {K_P: [1,\n")
    with pytest.raises(PresetError, match=r"bad\.yaml: line \d+: malformed YAML"):
        import_ros_files(ROS_FIELD, bad, name="x")
    with pytest.raises(PresetError, match=r"missing\.yaml: cannot read"):
        import_ros_files(ROS_FIELD, tmp_path / "missing.yaml", name="x")
