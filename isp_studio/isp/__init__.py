"""The pure ISP library: fields, constraint transforms, τ, the camera model and the controller.

numpy, OpenCV and the standard library only: nothing here imports viser, pymunk or a layer above
(`sim2d`, `runtime`, `panels`, `server`); a test enforces it.
"""

from .camera import PinholeCamera
from .control import (
    Command,
    ControlSet,
    Decision,
    band_rows,
    control_set,
    erode_profile,
    reduce_band,
    sd_control,
)
from .field import ISPField, ISPFieldError
from .frame import Frame
from .params import ParamError, Params
from .pipeline import PipelineOutput, PipelineState, initial_state, run_pipeline
from .tau import (
    LabelScales,
    braking_adequate,
    measure_label_scales,
    tau_from_scale,
    tau_from_scale_history,
    tau_rate,
)
from .transforms import ShapeParams, hard_constraint, soft_constraint

__all__ = [
    "Command",
    "ControlSet",
    "Decision",
    "Frame",
    "ISPField",
    "ISPFieldError",
    "LabelScales",
    "ParamError",
    "Params",
    "PinholeCamera",
    "PipelineOutput",
    "PipelineState",
    "ShapeParams",
    "band_rows",
    "braking_adequate",
    "control_set",
    "erode_profile",
    "hard_constraint",
    "initial_state",
    "measure_label_scales",
    "reduce_band",
    "run_pipeline",
    "sd_control",
    "soft_constraint",
    "tau_from_scale",
    "tau_from_scale_history",
    "tau_rate",
]
