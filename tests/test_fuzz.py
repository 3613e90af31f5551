"""Fuzzing the two boundaries where outside data enters: the preset loader and `run_pipeline`.

Preset loader: random YAML documents — text built from a YAML grammar with tags (object
constructors included), anchors, aliases, merges and directives; random nested Python values
dumped as YAML; valid presets with one leaf replaced by a random value; random bytes and byte
flips of a valid file. Each gives either a valid `Preset` (which round-trips through
`dump_preset`) or one `PresetError` line naming the source — never another exception, never a
warning (pytest runs with `filterwarnings = error`), and never a constructed object: a marker
file that `!!python/object/apply:os.system` would create never appears.

Pipeline: random label images (uint16, boxes and noise, ids up to 65535, sizes that change
mid-run), depth with inf and NaN, any dt from `MIN_DT_S` (1e-9 s) to 1.7e308, any finite
guidance (θ_d up to ±1.8e308) and heading, random parameter snapshots including the declared
extremes → a command with finite steer and an accel inside the accel shape's range ([-1, 1] by
default), fields that hold no NaN and no `+inf`. A frame whose desired bearing, desired accel,
heading or dt is NaN or infinite (or dt below `MIN_DT_S`) is refused with a ValueError naming
the field: `run_pipeline` checks the frame first (a NaN a_d used to come out as a NaN accel).
Every numeric parameter at each end of its declared range also gives a finite command.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from isp_studio.isp.field import ISPField, ISPFieldError
from isp_studio.isp.frame import Frame
from isp_studio.isp.params import ParamError, Params, declarations, from_flat
from isp_studio.isp.pipeline import MIN_DT_S, initial_state, run_pipeline
from isp_studio.preset import Preset, PresetError, dump_preset, preset_from_text

SOURCE = "fuzz.yaml"

#: What `!!python/object/apply:os.system` in a fuzzed document would create if it ran.
MARKER = Path(tempfile.gettempdir()) / f"isp-studio-fuzz-marker-{os.getpid()}"
_PAYLOAD = json.dumps([f"touch {MARKER}"])

# ----------------------------------------------------------------------------------------------
# The preset loader


def _assert_preset_or_preset_error(data: str | bytes) -> None:
    try:
        preset = preset_from_text(data, SOURCE)
    except PresetError as err:
        text = str(err)
        assert text.startswith(f"{SOURCE}: "), text
        assert "\n" not in text and "\r" not in text, text
        assert len(text.splitlines()) == 1, text
        text.encode("utf-8")  # printable: no surrogate got into the message
        assert not MARKER.exists(), "a YAML tag ran a command"
        return
    assert not MARKER.exists(), "a YAML tag ran a command"
    assert isinstance(preset, Preset)
    assert isinstance(preset.params, Params)
    # Every string a preset keeps can be shown (viser's messages and stdout encode UTF-8).
    for text in (preset.name, preset.description, preset.source):
        text.encode("utf-8")
    for entry in preset.regression:
        entry.scenario.encode("utf-8")
    for _path, value in preset.params.flat().items():
        assert not isinstance(value, float) or math.isfinite(value)
    again = preset_from_text(dump_preset(preset), SOURCE)
    assert again.params == preset.params
    assert again.regression == preset.regression


_TAGS = (
    "!!python/object/apply:os.system",
    "!!python/object/new:os.system",
    "!!python/object:os.system",
    "!!python/name:os.system",
    "!!python/module:os",
    "!!python/tuple",
    "!!python/bytes",
    "!!binary",
    "!!timestamp",
    "!!set",
    "!!omap",
    "!!pairs",
    "!!str",
    "!!int",
    "!!float",
    "!!bool",
    "!!null",
    "!!map",
    "!!seq",
    "!!merge",
    "!local",
    "!",
    "!<tag:yaml.org,2002:python/object/apply:os.system>",
    "!<tag:example.com,2000:thing>",
)

_TOKENS = (
    "0", "1", "-1", "2", "1.5", "-0.0", "1e-3", "1E5", "1e999", "-1e999", "1_000", "0x1F",
    "0o17", "0b101", "017", ".nan", ".NaN", ".inf", "-.inf", "+.inf", "true", "false", "yes",
    "no", "on", "off", "null", "~", "''", '""', "12:30:00", "2001-12-14", "2001-12-14t21:59:43Z",
    "min", "mean", "block", "ignore", "head_on", "crowd", "nowhere", "'>=1.0'", "'<= 30'",
    "'==inf'", "'> nan'", "default", "../../etc/passwd", "/etc/passwd",
)  # fmt: skip

#: Every key name a preset knows, so that random documents reach the deep validation paths.
_KNOWN_KEYS = sorted(
    {part for leaf in declarations() for part in leaf.path.split(".")}
    | {"schema_version", "name", "description", "regression", "scenario", "seed", "agents",
       "duration_s", "expect", "collisions", "reached_goal", "min_ttc_s", "time_to_goal_s",
       "<<"}
)  # fmt: skip


def _quoted(text: str) -> str:
    return json.dumps(text)  # a JSON string is a YAML double-quoted scalar


#: Text with lone surrogates too: `_quoted` writes them as `\\ud800` escapes (and a character
#: beyond U+FFFF as an escaped pair), which YAML reads back as surrogate code points.
_characters = st.characters() | st.characters(categories=["Cs"])
_yaml_keys = st.sampled_from(_KNOWN_KEYS) | st.text(_characters, max_size=8).map(_quoted)
_yaml_scalars = (
    st.sampled_from(_TOKENS)
    | st.text(_characters, max_size=12).map(_quoted)
    | st.integers(-(2**70), 2**70).map(str)
    | st.floats().map(repr)
)


@st.composite
def _decorated(draw, node: str) -> str:
    """`node` with an optional anchor and tag in front (and sometimes an alias instead)."""
    if draw(st.integers(0, 9)) == 0:
        return "*" + draw(st.sampled_from(["a", "b", "missing"]))
    prefix = ""
    if draw(st.integers(0, 5)) == 0:
        prefix += "&" + draw(st.sampled_from(["a", "b"])) + " "
    if draw(st.integers(0, 3)) == 0:
        prefix += draw(st.sampled_from(_TAGS)) + " "
    return prefix + node


def _flow_node(children: st.SearchStrategy[str]) -> st.SearchStrategy[str]:
    sequences = st.lists(children, max_size=4).map(lambda items: "[" + ", ".join(items) + "]")
    mappings = st.lists(st.tuples(_yaml_keys, children), max_size=4).map(
        lambda pairs: "{" + ", ".join(f"{k}: {v}" for k, v in pairs) + "}"
    )
    return (sequences | mappings).flatmap(_decorated)


_yaml_nodes = st.recursive(_yaml_scalars.flatmap(_decorated), _flow_node, max_leaves=16)
_os_system = st.just(f"!!python/object/apply:os.system {_PAYLOAD}")


@st.composite
def yaml_texts(draw) -> str:
    """A YAML document as text: a block mapping of known and random keys, or any node."""
    head = draw(st.sampled_from([
        "", "%YAML 1.1\n---\n", "%YAML 1.2\n---\n", "---\n",
        "%TAG !py! tag:yaml.org,2002:python/\n---\n",
    ]))  # fmt: skip
    if draw(st.booleans()):
        lines = []
        if draw(st.integers(0, 4)) > 0:
            lines.append("schema_version: " + draw(st.sampled_from(["1", "2", "'1'", "1.0"])))
        for key, value in draw(
            st.lists(st.tuples(_yaml_keys, _yaml_nodes | _os_system), max_size=6)
        ):
            lines.append(f"{key}: {value}")
        if "!py!" in head and draw(st.booleans()):
            lines.append(f"hard: !py!object/apply:os.system {_PAYLOAD}")
        body = "\n".join(lines) + "\n"
    else:
        body = draw(_yaml_nodes | _os_system) + "\n"
    tail = draw(st.sampled_from(["", "...\n", "---\nschema_version: 1\n"]))
    return head + body + tail


@settings(max_examples=400, deadline=None)
@given(yaml_texts())
# Found by this test: PyYAML's own constructors raise KeyError, ValueError, IndexError,
# AttributeError or TypeError for an explicitly tagged scalar they cannot read.
@example("!!bool 0\n")
@example("schema_version: 1\nhard: {alpha: !!float x}\n")
@example("schema_version: 1\nname: !!timestamp 0\n")
@example("schema_version: 1\ncontrol: {k_p: !!int ''}\n")
@example("schema_version: 1\nhard: !!set [1]\n")
# Found by this test: a key written as an escaped surrogate pair escaped msgspec.convert as
# UnicodeEncodeError (issue 12). Its siblings: a lone surrogate in a nested key (the same
# error), and in a string value (it loaded, and broke the studio's messages).
@example('schema_version: 1\n"\\ud800\\udc00": []\n')
@example('schema_version: 1\nhard: {"\\udfff": 1}\n')
@example('schema_version: 1\ndescription: "\\ud800"\n')
def test_random_yaml_text_with_tags_loads_or_gives_one_preset_error(text: str) -> None:
    _assert_preset_or_preset_error(text)


_py_scalars = (
    st.none()
    | st.booleans()
    | st.integers(-(2**70), 2**70)
    | st.floats()
    | st.text(max_size=20)
    | st.sampled_from(["min", "mean", "head_on", ">=1.0", "==inf", "1e-3", ".nan"])
)
_py_values = st.recursive(
    _py_scalars,
    lambda children: (
        st.lists(children, max_size=4)
        | st.dictionaries(st.sampled_from(_KNOWN_KEYS) | st.text(max_size=6), children, max_size=4)
    ),
    max_leaves=20,
)


@settings(max_examples=300, deadline=None)
@given(
    st.dictionaries(st.sampled_from(_KNOWN_KEYS) | st.text(max_size=6), _py_values, max_size=6),
    st.booleans(),
)
# Found by this test: a key holding a newline made the error two lines long.
@example({"\n": [math.inf]}, True)
def test_random_nested_documents_load_or_give_one_preset_error(
    document: dict, versioned: bool
) -> None:
    if versioned:
        document = {"schema_version": 1, **document}
    _assert_preset_or_preset_error(yaml.safe_dump(document, allow_unicode=True))


_FULL = yaml.safe_load(dump_preset(Preset(name="full")))


def _paths(node: object, prefix: tuple = ()) -> list[tuple]:
    if isinstance(node, dict):
        out = [prefix] if prefix else []
        for key, value in node.items():
            out.extend(_paths(value, (*prefix, key)))
        return out
    return [prefix]


_FULL_PATHS = _paths(_FULL)


@settings(max_examples=250, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.sampled_from(_FULL_PATHS), st.sampled_from(["set", "delete", "add"]), _py_values
        ),
        min_size=1,
        max_size=3,
    )
)
def test_a_valid_preset_with_random_leaves_replaced_loads_or_gives_one_preset_error(
    edits: list[tuple[tuple, str, object]],
) -> None:
    document = json.loads(json.dumps(_FULL))
    for path, action, value in edits:
        node = document
        for part in path[:-1]:
            if not isinstance(node, dict) or part not in node:
                break
            node = node[part]
        else:
            if not isinstance(node, dict):
                continue
            if action == "set":
                node[path[-1]] = value
            elif action == "delete":
                node.pop(path[-1], None)
            else:
                node[f"{path[-1]}_extra"] = value
    _assert_preset_or_preset_error(yaml.safe_dump(document, allow_unicode=True))


_VALID_BYTES = dump_preset(Preset(name="bytes", description="ünïcode")).encode("utf-8")


@settings(max_examples=300, deadline=None)
@given(
    st.binary(max_size=400)
    | st.lists(
        st.tuples(st.integers(0, len(_VALID_BYTES) - 1), st.integers(0, 255)),
        min_size=1,
        max_size=8,
    ).map(lambda flips: _flip(_VALID_BYTES, flips))
)
def test_random_bytes_and_flipped_bytes_load_or_give_one_preset_error(data: bytes) -> None:
    _assert_preset_or_preset_error(data)


def _flip(data: bytes, flips: list[tuple[int, int]]) -> bytes:
    out = bytearray(data)
    for index, byte in flips:
        out[index] = byte
    return bytes(out)


@pytest.mark.parametrize(
    "text",
    [
        f"!!python/object/apply:os.system {_PAYLOAD}\n",
        f"schema_version: 1\nname: !!python/object/apply:os.system {_PAYLOAD}\n",
        f"schema_version: 1\nhard: !!python/object/apply:os.system {_PAYLOAD}\n",
        f"%TAG !py! tag:yaml.org,2002:python/\n---\nx: !py!object/apply:os.system {_PAYLOAD}\n",
        f"schema_version: 1\nx: !<tag:yaml.org,2002:python/object/apply:os.system> {_PAYLOAD}\n",
        "schema_version: 1\nhard: !!python/object/new:os.system [echo]\n",
        "schema_version: 1\nname: !!python/name:os.system\n",
    ],
    ids=["top", "name", "section", "tag-directive", "verbatim", "new", "name-tag"],
)
def test_object_constructing_tags_are_refused_and_never_run(text: str) -> None:
    with pytest.raises(PresetError, match="YAML tag not allowed"):
        preset_from_text(text, SOURCE)
    assert not MARKER.exists()


# ----------------------------------------------------------------------------------------------
# The field boundary


@settings(max_examples=100, deadline=None)
@given(
    hnp.arrays(
        np.float32,
        hnp.array_shapes(min_dims=1, max_dims=2, max_side=6),
        elements=st.floats(width=32),
    ),
    st.sampled_from([math.nan, math.inf]),
)
def test_a_field_refuses_nan_and_plus_inf_at_construction(
    potential: np.ndarray, bad: float
) -> None:
    potential = potential.copy()
    potential.flat[0] = bad
    with pytest.raises(ISPFieldError):
        ISPField(potential)
    with pytest.raises(ISPFieldError):
        ISPField(np.zeros_like(potential), rate=potential)


# ----------------------------------------------------------------------------------------------
# run_pipeline

#: Label ids the fuzzer paints with: small ones, and the top of uint16 (the state grows to it).
_LABEL_IDS = st.sampled_from([1, 1, 2, 3, 4, 9, 200, 65535])


@st.composite
def label_images(draw, height: int, width: int) -> np.ndarray:
    """Boxes of random labels over nothing, sometimes with per-pixel noise."""
    labels = np.zeros((height, width), dtype=np.uint16)
    for _ in range(draw(st.integers(0, 4))):
        top, bottom = sorted(draw(st.tuples(st.integers(0, height), st.integers(0, height))))
        left, right = sorted(draw(st.tuples(st.integers(0, width), st.integers(0, width))))
        labels[top:bottom, left:right] = draw(_LABEL_IDS)
    if draw(st.integers(0, 4)) == 0:
        noise = draw(
            hnp.arrays(np.uint16, (height, width), elements=st.sampled_from([0, 0, 1, 5, 65535]))
        )
        labels = np.where(noise > 0, noise, labels).astype(np.uint16)
    return labels


_any_finite = st.floats(allow_nan=False, allow_infinity=False)
_dt = st.floats(min_value=MIN_DT_S, max_value=1e308) | st.sampled_from(
    [1.0 / 30.0, MIN_DT_S, 1e-6, 1e300, 1.7e308]
)
_guidance = st.floats(-4.0, 4.0) | _any_finite


@st.composite
def frames(draw, height: int, width: int, t_s: float) -> Frame:
    labels = draw(label_images(height, width))
    depth = draw(
        hnp.arrays(
            np.float32,
            (height, width),
            elements=st.floats(width=32) | st.sampled_from([np.inf, np.nan]),
        )
    )
    return Frame(
        labels=labels,
        depth_m=depth,
        t_s=t_s,
        dt_s=draw(_dt),
        desired_bearing_rad=draw(_guidance),
        desired_accel=draw(_guidance),
        speed_mps=draw(_any_finite),
        heading_rad=draw(st.floats(-10.0, 10.0) | _any_finite),
    )


def _leaf_value(leaf, draw):
    spec = leaf.spec
    if spec.choices is not None:
        return draw(st.sampled_from(spec.choices))
    if leaf.kind is bool:
        return draw(st.booleans())
    choices = [leaf.default]
    if spec.lo is not None:
        choices.append(
            spec.lo if not spec.lo_open else (spec.lo + (1 if leaf.kind is int else 1e-6))
        )
    if spec.hi is not None:
        choices.append(spec.hi if not spec.hi_open else spec.hi - 1e-6)
    value = draw(st.sampled_from(choices))
    return int(value) if leaf.kind is int else float(value)


@st.composite
def param_snapshots(draw) -> Params:
    """Defaults, with a few leaves (or all) moved to their declared ends or other choices."""
    leaves = declarations()
    chosen = draw(st.sets(st.sampled_from(leaves), max_size=len(leaves)))
    flat = Params().flat()
    for leaf in chosen:
        flat[leaf.path] = _leaf_value(leaf, draw)
    try:
        return from_flat(flat)
    except ParamError:  # a cross-field rule (range_min > range_max)
        assume(False)
        raise


def _assert_valid_output(out, params: Params) -> None:
    command = out.command
    assert math.isfinite(command.steer_rad), command
    assert abs(command.steer_rad) < math.pi / 2, command
    assert math.isfinite(command.accel), command
    shape = params.control.accel_shape
    assert shape.range_min <= command.accel <= shape.range_max, command
    assert -1.0 <= command.accel <= 1.0, command
    if out.hard_field is not None:
        potential = out.hard_field.potential
        assert not np.isnan(potential).any() and not np.isposinf(potential).any()
        assert np.isfinite(out.hard_field.rate).all()
    cset = out.control_set
    for array in (cset.band_potential, cset.eroded_potential, cset.a_max):
        assert not np.isnan(array).any()
    assert np.isfinite(cset.band_rate).all() and np.isfinite(cset.eroded_rate).all()
    assert np.isfinite(out.decision.guidance_bias).all()
    assert np.isfinite(out.decision.control_set_bias).all()
    assert not np.isnan(out.tau_s).any()
    assert not np.isnan(out.hard_potential).any() and not np.isposinf(out.hard_potential).any()


@settings(
    max_examples=100,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(
    st.data(),
    param_snapshots(),
    st.integers(1, 24),
    st.integers(1, 48),
    st.integers(1, 4),
    st.booleans(),
)
def test_random_frames_give_a_finite_command_in_range(
    data: st.DataObject, params: Params, height: int, width: int, count: int, full: bool
) -> None:
    state = initial_state(params.perception.window_frames)
    for k in range(count):
        if data.draw(st.integers(0, 5)) == 0:  # the image size changes mid-run (camera params)
            height, width = data.draw(st.integers(1, 24)), data.draw(st.integers(1, 48))
        frame = data.draw(frames(height, width, t_s=k / 30.0))
        out = run_pipeline(frame, params, state, full=full)
        _assert_valid_output(out, params)
        state = out.state


@settings(max_examples=60, deadline=None)
@given(
    st.sampled_from(["desired_bearing_rad", "desired_accel", "heading_rad", "dt_s"]),
    st.sampled_from([math.nan, math.inf, -math.inf]),
    st.integers(0, 3),
)
def test_a_non_finite_frame_scalar_is_refused_naming_the_field(
    name: str, bad: float, frames_before: int
) -> None:
    labels = np.zeros((12, 16), np.uint16)
    labels[3:9, 4:8] = 1
    good = dict(
        labels=labels,
        depth_m=np.full((12, 16), np.inf, np.float32),
        t_s=0.0,
        dt_s=1 / 30,
        desired_bearing_rad=0.1,
        desired_accel=0.5,
        heading_rad=0.0,
    )
    params = Params()
    state = initial_state(params.perception.window_frames)
    for _ in range(frames_before):  # a state with history, so refusal is not just "first frame"
        state = run_pipeline(Frame(**good), params, state).state
    with pytest.raises(ValueError, match=rf"frame\.{name} must be finite"):
        run_pipeline(Frame(**{**good, name: bad}), params, state)


@pytest.mark.parametrize("dt_s", [0.0, -1.0, -1e-300, 5e-324, 1e-300, MIN_DT_S / 2])
def test_a_non_positive_or_subnanosecond_dt_is_refused_naming_the_field(dt_s: float) -> None:
    frame = Frame(
        labels=np.zeros((4, 4), np.uint16), depth_m=np.zeros((4, 4), np.float32), t_s=0.0, dt_s=dt_s
    )
    with pytest.raises(ValueError, match=r"frame\.dt_s must be finite and >= 1e-09 s"):
        run_pipeline(frame, Params(), initial_state())


def _end_values(leaf) -> list:
    spec = leaf.spec
    if spec.choices is not None or leaf.kind is bool or spec.lo is None or spec.hi is None:
        return []
    lo = spec.lo if not spec.lo_open else spec.lo + (1 if leaf.kind is int else 1e-6)
    hi = spec.hi if not spec.hi_open else spec.hi - 1e-6
    return [leaf.kind(lo), leaf.kind(hi)]


def _valid_with(path: str, value: float) -> bool:
    try:
        Params().replace(path, value)
    except ParamError:  # a cross-field rule with the other end's default (range_min > max)
        return False
    return True


#: Each numeric leaf the pipeline reads at each end of its declared range, with the widest
#: camera (170°: the largest bearings, so the strongest yaw decay).
_EXTREMES = [
    (leaf.path, value)
    for leaf in declarations()
    if not leaf.path.startswith("vehicle.") and leaf.path != "camera.hfov_deg"
    for value in _end_values(leaf)
    if _valid_with(leaf.path, value)
]


@pytest.mark.parametrize(("path", "value"), _EXTREMES, ids=[f"{p}={v:g}" for p, v in _EXTREMES])
def test_every_declared_end_value_gives_a_finite_command(path: str, value: float) -> None:
    """A preset may hold any declared value; none may make the pipeline raise or NaN."""
    params = Params().replace(path, value).replace("camera.hfov_deg", 170.0)
    state = initial_state(params.perception.window_frames)
    height, width = 24, 48
    for k in range(4):  # a box that grows: approaching, so τ is finite after two frames
        labels = np.zeros((height, width), np.uint16)
        half = 3 + 2 * k
        labels[12 - half : 12 + half, 24 - half : 24 + half] = 1
        labels[10:14, 0:4] = 2
        frame = Frame(
            labels=labels,
            depth_m=np.ones((height, width), np.float32),
            t_s=k / 30,
            dt_s=1 / 30,
            desired_bearing_rad=0.3,
            desired_accel=0.5,
        )
        out = run_pipeline(frame, params, state)
        _assert_valid_output(out, params)
        state = out.state
