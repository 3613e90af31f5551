"""viser panels of the studio. Each panel owns its handles and only draws precomputed results.

Panels never touch pymunk or step the world: their callbacks post commands to the sim thread or
swap the parameter snapshot (`commands.py`), and their `draw(view)` / `on_params(params)`
methods run on the display thread with immutable inputs.
"""

from .commands import (
    CommandQueue,
    Hold,
    LatestSlot,
    ParamsSlot,
    Play,
    Published,
    Record,
    Reset,
    SetPreset,
    SetSpeed,
    SimCommand,
    SimStatus,
    Step,
    Switch,
)
from .metrics_panel import MetricsPanel
from .overview_panel import OverviewPanel
from .params_panel import ParamsPanel, control_kind
from .plots_panel import CurvesPanel, ProfilesPanel
from .presets_panel import PresetsPanel
from .sim_panel import SimPanel
from .views_panel import ViewsPanel
from .world_panel import WorldPanel

__all__ = [
    "CommandQueue",
    "CurvesPanel",
    "Hold",
    "LatestSlot",
    "MetricsPanel",
    "OverviewPanel",
    "ParamsPanel",
    "ParamsSlot",
    "Play",
    "PresetsPanel",
    "ProfilesPanel",
    "Published",
    "Record",
    "Reset",
    "SetPreset",
    "SetSpeed",
    "SimCommand",
    "SimPanel",
    "SimStatus",
    "Step",
    "Switch",
    "ViewsPanel",
    "WorldPanel",
    "control_kind",
]
