"""A studio with a 160×120 camera at 4× speed, recording into a given folder (tests only)."""

from __future__ import annotations

from pathlib import Path

import viser

from isp_studio.isp.params import Params
from isp_studio.preset import Preset
from isp_studio.server import Studio

SMALL = Params().replace("camera.width_px", 160).replace("camera.height_px", 120)
FRAMES = 60


def make_studio(recordings_dir: Path) -> tuple[Studio, viser.ViserServer]:
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    studio = Studio(
        server,
        preset=Preset("small", params=SMALL),
        scenario="head_on",
        playing=False,
        speed=4.0,
        recordings_dir=recordings_dir,
    )
    studio.start()
    return studio, server
