"""Import of the reference implementation's ROS parameter files into a preset."""

from __future__ import annotations

import os
import types
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

from .model import SCHEMA_VERSION, Preset, PresetError, check_name, one_line
from .schema import describe_value, params_from_sections, preset_from_data, valid_text
from .store import display_path
from .yamlio import parse_yaml, read_preset_file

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
            raise PresetError(
                source, f"expected a mapping at the top level, got {describe_value(data)}"
            )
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
    field_params = valid_text(field_params, field_source)
    controller_params = valid_text(controller_params, controller_source)

    mapped: dict[str, tuple[str, Any]] = {}  # parameter path → (ROS key, value)
    unmapped: list[str] = []
    for key, value in field_params.items():
        section = ROS_FIELD_SECTIONS.get(key)
        if section is None:
            unmapped.extend(ros_key for ros_key, _ in _flatten({key: value}))
            continue
        if not isinstance(value, Mapping):
            raise PresetError(field_source, f"expected a mapping, got {describe_value(value)}", key)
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
            preset_from_data(alone, source, name)
        except PresetError as err:
            unmapped.append(f"{ros_key} ({err.key}: {err.rule})")
            continue
        accepted[path] = value
    while True:
        try:
            params = params_from_sections(_nest(accepted), source)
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
    return Preset(name=name, description=text, params=params, source=one_line(source)), unmapped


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
    field_source, controller_source = (
        display_path(Path(field_path)),
        display_path(Path(controller_path)),
    )
    field_raw = parse_yaml(read_preset_file(Path(field_path), field_source), field_source)
    controller_raw = parse_yaml(
        read_preset_file(Path(controller_path), controller_source), controller_source
    )
    return import_ros(
        field_raw,
        controller_raw,
        name=name,
        # The names as messages show them: a file name need not be valid text (its
        # undecodable bytes are surrogates), and the description is saved and shown.
        description=f"Imported from the reference ROS parameter files {one_line(field_source)} "
        f"and {one_line(controller_source)}.",
        field_source=field_source,
        controller_source=controller_source,
    )
