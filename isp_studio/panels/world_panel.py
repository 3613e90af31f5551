"""The world in viser's 3-D canvas, drawn from `WorldSnapshot`s (never from the pymunk world).

Scene nodes are created once per run and then only moved:

- static obstacles (boxes, walls, poles) are two batched meshes built when a run starts;
- agents (cars: boxes, people: cylinders) are two batched meshes whose per-instance positions
  and orientations are updated; one message per mesh whatever the number of agents, so a
  1000-person crowd costs what one person does (a node per agent would be 1000 messages);
- the ego is one frame (`/ego`) holding its body and camera frustum: moving it is one update;
- the trail is one line-segment node, subsampled to at most `TRAIL_MAX_SEGMENTS`.

Objects take the colour of their label in the camera's label view (`render.label_palette`), so
the 3-D world and the label image can be matched by eye.

Cost in the browser. viser renders on demand, but every scene update keeps the canvas
rendering for a 250 ms settle window, so a scene updated a few times a second is rendered
continuously. Without a GPU (Chromium's software WebGL, as on the 2-core test box) that render
loop takes most of a core and starves everything else in the page: measured there (with other
jobs loading the box), the camera images reached the page 25–34 times a second with the 3-D
view frozen and 9–17 times with it moving. Hence:

- the scene is redrawn at most `max_hz` times a second (the "3D view [Hz]" control, default
  `SCENE_MAX_HZ`) while the sim runs; at 0 it is drawn when a run starts and whenever the sim
  is paused, and a line under the control says which moment it shows;
- nothing casts or receives shadows: the shadow pass roughly doubled the render cost (camera
  images ~9 → ~17 frames/s when it was turned off);
- no environment map (image-based lighting): without it a 3-D frame costs ~30 % less (the page's
  animation frames went 8.4 → 12.8 a second, idle box); a hemisphere light replaces it;
- the default rate is 1 Hz. Each update keeps the canvas rendering for 250 ms, and the page's
  main thread waits for those frames: the compositor reads the canvas back at the commit after
  a new 3-D frame (in Chromium's trace at 2 Hz, 25 waits in 11.5 s, 4.5 s in all, up to 340 ms
  each), and no image can change meanwhile. The scene is 12 draw calls and 6 k triangles, and
  a canvas a hundredth the size (`?fixedDpr=0.1`) still cost the GPU process about half as
  much: the number of 3-D frames is the lever, not their content. `python -m benchmarks
  --only studio` on the 2-core box (crowd, the overview shown): the overview's images reached
  the page 18.1 times a second at 2 Hz with the detail tabs at 10 Hz, 24.9–27.1 at 1 Hz with
  them at 5 Hz (four runs); an hour later 1 Hz cost a third of the frames
  (`benchmarks/RESULTS.md` §4). 0 is not the default: the world would not follow the run,
  and a page applies a batch of GUI updates at once, in the task that received it, unless a
  scene update waits ahead of it for the next animation frame. With the scene frozen a page
  that falls behind handles every frame separately and may never catch up: three pages opened
  at once while crowd played did not show their controls within 60 s (10–72 s at 1 Hz).
  With a GPU, raise it to 10.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
import viser

from .. import render
from ..isp.params import Params
from .commands import Published

#: The 3-D scene is redrawn at most this often by default while the sim plays (positions,
#: trail); 0: only when a run starts and whenever the sim is paused or held.
SCENE_MAX_HZ = 1.0
#: Upper end of the "3D view [Hz]" control.
SCENE_HZ_LIMIT = 10.0
#: The trail is subsampled to at most this many segments.
TRAIL_MAX_SEGMENTS = 400
#: Height of the ego's drawn body [m] (the world is 2-D; this is for display only).
EGO_BODY_HEIGHT_M = 0.8
#: Length of the drawn camera frustum [m].
FRUSTUM_SCALE_M = 1.5

#: Passed to every mesh (see the module docstring).
_NO_SHADOW = {"cast_shadow": False, "receive_shadow": False}

EGO_RGB = (250, 250, 250)
GOAL_RGB = (64, 192, 87)
TRAIL_RGB = (255, 146, 43)


def _unit_box() -> tuple[np.ndarray, np.ndarray]:
    """A unit cube centred on the origin: (8, 3) vertices, (12, 3) outward-wound faces."""
    v = np.array(
        [[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)], dtype=np.float32
    )
    faces = np.array(
        [
            [0, 1, 3],
            [0, 3, 2],  # x = -0.5
            [4, 6, 7],
            [4, 7, 5],  # x = +0.5
            [0, 4, 5],
            [0, 5, 1],  # y = -0.5
            [2, 3, 7],
            [2, 7, 6],  # y = +0.5
            [0, 2, 6],
            [0, 6, 4],  # z = -0.5
            [1, 5, 7],
            [1, 7, 3],  # z = +0.5
        ],
        dtype=np.uint32,
    )
    return v, faces


def _unit_cylinder(segments: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """A cylinder of radius 1 and height 1 centred on the origin (axis z)."""
    angles = np.linspace(0.0, 2.0 * math.pi, segments, endpoint=False)
    ring = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    bottom = np.column_stack([ring, np.full(segments, -0.5)])
    top = np.column_stack([ring, np.full(segments, 0.5)])
    vertices = np.vstack([bottom, top, [[0, 0, -0.5], [0, 0, 0.5]]]).astype(np.float32)
    cb, ct = 2 * segments, 2 * segments + 1
    faces = []
    for i in range(segments):
        j = (i + 1) % segments
        faces += [[i, j, segments + j], [i, segments + j, segments + i]]
        faces += [[cb, j, i], [ct, segments + i, segments + j]]
    return vertices, np.asarray(faces, dtype=np.uint32)


_BOX = _unit_box()
_CYLINDER = _unit_cylinder()


def yaw_wxyz(yaw_rad: np.ndarray | float) -> np.ndarray:
    """Quaternions (w, x, y, z) of rotations by `yaw_rad` about +z; shape (..., 4)."""
    half = 0.5 * np.asarray(yaw_rad, dtype=np.float64)
    zeros = np.zeros_like(half)
    return np.stack([np.cos(half), zeros, zeros, np.sin(half)], axis=-1)


#: Camera frame in the ego frame. viser frustums look along +z with +x right and +y down
#: (OpenCV); the ego has x forward, y left, z up. Columns: camera x, y, z in ego coordinates.
_CAMERA_IN_EGO = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def _matrix_wxyz(m: np.ndarray) -> tuple[float, float, float, float]:
    """Quaternion (w, x, y, z) of a proper rotation matrix (trace > -1 branch suffices here)."""
    w = math.sqrt(max(0.0, 1.0 + m[0, 0] + m[1, 1] + m[2, 2])) / 2.0
    x = math.copysign(
        math.sqrt(max(0.0, 1.0 + m[0, 0] - m[1, 1] - m[2, 2])) / 2.0, m[2, 1] - m[1, 2]
    )
    y = math.copysign(
        math.sqrt(max(0.0, 1.0 - m[0, 0] + m[1, 1] - m[2, 2])) / 2.0, m[0, 2] - m[2, 0]
    )
    z = math.copysign(
        math.sqrt(max(0.0, 1.0 - m[0, 0] - m[1, 1] + m[2, 2])) / 2.0, m[1, 0] - m[0, 1]
    )
    return (w, x, y, z)


def _wall_boxes(snap: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Walls as boxes: centres (K, 2), sizes (K, 2) (length, thickness), yaws (K,), labels."""
    ends = snap.wall_endpoints_xy.reshape(-1, 2, 2)
    delta = ends[:, 1] - ends[:, 0]
    length = np.hypot(delta[:, 0], delta[:, 1])
    sizes = np.stack([length + snap.wall_thickness_m, snap.wall_thickness_m], axis=1)
    return ends.mean(axis=1), sizes, np.arctan2(delta[:, 1], delta[:, 0]), snap.wall_labels


class WorldPanel:
    """Ground grid, obstacles with their heights, agents, the ego with its frustum, goal, trail.

    Args:
        server: the viser server (its scene, and its clients' cameras on a new scenario).
        params: the starting parameters (camera frustum).
        gui: where to put the "3D view [Hz]" control (the caller's container context).
        max_hz: the starting redraw rate of the scene.
    """

    def __init__(
        self,
        server: viser.ViserServer,
        params: Params,
        gui: viser.GuiApi,
        *,
        max_hz: float = SCENE_MAX_HZ,
    ) -> None:
        self._server = server
        self._gui_rate = gui.add_slider(
            "3D view [Hz]",
            min=0.0,
            max=SCENE_HZ_LIMIT,
            step=1.0,
            initial_value=float(max_hz),
            hint="how often the 3-D world is redrawn while the sim runs (0: when a run starts "
            "and when paused). Without a GPU each 3-D frame can hold the page's images up for "
            "a third of a second; with one, 10 is smooth.",
        )
        # Says which moment the 3-D view shows when it does not follow the run (it changes
        # only when the view is drawn or the rate is changed: every update is a message).
        self._gui_note = gui.add_markdown("")
        self._drawn_t_s: float | None = None
        self._note_of: float | None = None  # the drawn time the note names (None: no note)
        self._scene = server.scene
        self._scene.set_up_direction("+z")
        self._scene.configure_default_lights(cast_shadow=False)
        # No image-based lighting (see the module docstring); a hemisphere light keeps the
        # sides of the boxes readable instead.
        self._scene.configure_environment_map(None)
        self._scene.add_light_hemisphere(
            "/lights/sky",
            sky_color=(255, 255, 255),
            ground_color=(120, 120, 120),
            intensity=1.0,
            position=(0.0, 0.0, 1.0),  # three.js points a hemisphere light along its position
        )
        self._run_key: tuple[object, ...] | None = None
        self._scenario: str | None = None
        self._last_draw_s = -math.inf
        self._palette = render.label_palette(256)
        self._camera_key: object = None
        self._view_target: tuple[np.ndarray, np.ndarray] = (
            np.array([-14.0, -12.0, 12.0]),
            np.array([20.0, 0.0, 0.0]),
        )
        self._scene_nodes: dict[str, Any] = {}
        self._agent_count = (0, 0)

        self._gui_ground = self._scene.add_grid(
            "/ground",
            width=200.0,
            height=200.0,
            plane="xy",
            cell_size=1.0,
            section_size=10.0,
            cell_color=(210, 210, 210),
            section_color=(150, 150, 150),
        )
        self._gui_ego = self._scene.add_frame("/ego", show_axes=False)
        self._gui_ego_body = self._scene.add_cylinder(
            "/ego/body",
            radius=0.5,
            height=EGO_BODY_HEIGHT_M,
            color=EGO_RGB,
            **_NO_SHADOW,
            position=(0.0, 0.0, EGO_BODY_HEIGHT_M / 2),  # viser cylinders stand along +z
        )
        self._gui_ego_nose = self._scene.add_box(
            "/ego/nose",
            color=(230, 60, 60),
            dimensions=(0.5, 0.2, 0.2),
            **_NO_SHADOW,
            position=(0.45, 0.0, EGO_BODY_HEIGHT_M),
        )
        self._gui_frustum: viser.CameraFrustumHandle | None = None
        self._gui_goal = self._scene.add_cylinder(
            "/goal",
            radius=1.0,
            height=0.05,
            color=GOAL_RGB,
            opacity=0.6,
            **_NO_SHADOW,
        )
        self._gui_goal_pole = self._scene.add_box(
            "/goal_pole",
            color=GOAL_RGB,
            dimensions=(0.08, 0.08, 2.5),
            **_NO_SHADOW,
        )
        self._gui_trail = self._scene.add_line_segments(
            "/trail",
            points=np.zeros((1, 2, 3), dtype=np.float32),
            colors=TRAIL_RGB,
            thickness=0.08,
            visible=False,
        )
        self.on_params(params)

    @property
    def max_hz(self) -> float:
        """The "3D view [Hz]" control's value (0: frozen while the sim runs)."""
        return float(self._gui_rate.value)

    @max_hz.setter
    def max_hz(self, value: float) -> None:
        self._gui_rate.value = float(min(max(value, 0.0), SCENE_HZ_LIMIT))

    # -- clients ---------------------------------------------------------------------------

    def on_connect(self, client: viser.ClientHandle) -> None:
        """Point a new client's camera at the scenario (called by viser on connect)."""
        position, look_at = self._view_target
        client.camera.position = position
        client.camera.look_at = look_at

    # -- parameters ------------------------------------------------------------------------

    def on_params(self, params: Params) -> None:
        """Rebuild the camera frustum when the camera's geometry changed."""
        camera = params.camera
        key = (camera.width_px, camera.height_px, camera.hfov_deg, camera.mount_height_m)
        if key == self._camera_key:
            return
        self._camera_key = key
        fx = (camera.width_px / 2) / math.tan(math.radians(camera.hfov_deg) / 2)
        vfov = 2.0 * math.atan((camera.height_px / 2) / fx)
        if self._gui_frustum is not None:
            self._gui_frustum.remove()
        self._gui_frustum = self._scene.add_camera_frustum(
            "/ego/camera",
            fov=vfov,
            aspect=camera.width_px / camera.height_px,
            scale=FRUSTUM_SCALE_M,
            color=(40, 120, 255),
            thickness=0.03,
            **_NO_SHADOW,
            wxyz=_matrix_wxyz(_CAMERA_IN_EGO),
            position=(0.0, 0.0, camera.mount_height_m),
        )

    # -- drawing (display thread) ----------------------------------------------------------

    def draw(self, view: Published) -> None:
        """Move everything to `view.snapshot` (at most `max_hz`; a new run always draws)."""
        status = view.status
        snap = view.snapshot
        run_key = (status.run_id, status.scenario, status.seed, status.agents)
        new_run = run_key != self._run_key
        now = time.monotonic()
        # Throttle only while running; a paused sim's last state must be drawn.
        max_hz = self.max_hz
        if (
            not new_run
            and status.playing
            and (max_hz <= 0.0 or now - self._last_draw_s < 1.0 / max_hz)
        ):
            self._show_note(max_hz, status.playing)
            return
        self._last_draw_s = now
        self._drawn_t_s = snap.t_s
        self._show_note(max_hz, status.playing)
        if new_run:
            self._run_key = run_key
            self._build_run(snap, scenario_changed=status.scenario != self._scenario)
            self._scenario = status.scenario
        self._update_agents(snap)
        x, y, heading = snap.ego_pose
        self._gui_ego.position = (x, y, 0.0)
        self._gui_ego.wxyz = tuple(yaw_wxyz(heading))
        self._update_trail(snap.trail_xy)

    def _show_note(self, max_hz: float, playing: bool) -> None:
        # Every frame while the sim plays: the text is made only when what it names changes.
        shown = self._drawn_t_s if max_hz <= 0.0 and playing else None
        if shown == self._note_of:
            return
        self._note_of = shown
        self._gui_note.content = (
            ""
            if shown is None
            else f"<small>3-D view: t = {shown:.1f} s, redrawn when a run starts and when "
            "paused; raise 3D view [Hz] to follow the run</small>"
        )

    def _colors(self, labels: np.ndarray) -> np.ndarray:
        if labels.size and int(labels.max()) >= self._palette.shape[0]:
            self._palette = render.label_palette(int(labels.max()) + 1)
        return self._palette[labels.astype(np.intp)]

    def _replace_node(self, key: str, factory: Any) -> None:
        old = self._scene_nodes.pop(key, None)
        if old is not None:
            old.remove()
        node = factory()
        if node is not None:
            self._scene_nodes[key] = node

    def _build_run(self, snap: Any, *, scenario_changed: bool) -> None:
        """Static obstacles, goal and ground for a new run; agent meshes are rebuilt too."""
        statics = ~snap.box_is_agent
        wall_c, wall_s, wall_yaw, wall_l = _wall_boxes(snap)
        centres = np.concatenate([snap.box_centers_xy[statics], wall_c])
        sizes = np.concatenate([snap.box_sizes_m[statics], wall_s])
        yaws = np.concatenate([snap.box_angles_rad[statics], wall_yaw])
        heights = np.concatenate([snap.box_heights_m[statics], snap.wall_heights_m])
        labels = np.concatenate([snap.box_labels[statics], wall_l])
        self._replace_node(
            "static_boxes",
            lambda: self._boxes("/static/boxes", centres, sizes, yaws, heights, labels),
        )
        poles = ~snap.circle_is_agent
        self._replace_node(
            "static_poles",
            lambda: self._cylinders(
                "/static/poles",
                snap.circle_centers_xy[poles],
                snap.circle_radii_m[poles],
                snap.circle_heights_m[poles],
                snap.circle_labels[poles],
            ),
        )
        self._agent_count = (-1, -1)  # force the agent meshes to be rebuilt
        self._update_agents(snap)

        gx, gy, gr = snap.goal
        self._gui_goal.position = (gx, gy, 0.025)
        self._gui_goal.scale = (gr, gr, 1.0)
        self._gui_goal_pole.position = (gx, gy, 1.25)
        self._gui_ego_body.scale = (snap.ego_radius_m / 0.5, snap.ego_radius_m / 0.5, 1.0)
        # Centre the ground and the default view on the span from the start to the goal.
        points = np.vstack(
            [[0.0, 0.0], [gx, gy], centres.reshape(-1, 2), snap.circle_centers_xy.reshape(-1, 2)]
        )
        lo, hi = points.min(axis=0), points.max(axis=0)
        centre = (lo + hi) / 2
        extent = float(max(hi[0] - lo[0], hi[1] - lo[1], 20.0))
        self._gui_ground.position = (float(centre[0]), float(centre[1]), 0.0)
        self._gui_ground.width = self._gui_ground.height = float(math.ceil(extent * 1.6 / 10) * 10)
        # From behind and to the right of the start, looking a third of the way down the
        # course: the ego, its frustum and what it drives into are all in view.
        look_at = np.array([lo[0] + 0.35 * (hi[0] - lo[0]), centre[1], 0.0])
        position = np.array([lo[0] - 0.12 * extent, centre[1] - 0.32 * extent, 0.28 * extent])
        self._view_target = (position, look_at)
        if scenario_changed:
            for client in self._server.get_clients().values():
                self.on_connect(client)

    def _boxes(
        self,
        name: str,
        centres: np.ndarray,
        sizes: np.ndarray,
        yaws: np.ndarray,
        heights: np.ndarray,
        labels: np.ndarray,
    ) -> Any:
        count = centres.shape[0]
        if count == 0:
            return None
        positions = np.column_stack([centres, heights / 2])
        scales = np.column_stack([sizes, heights])
        return self._scene.add_batched_meshes_simple(
            name,
            *_BOX,
            batched_wxyzs=yaw_wxyz(yaws),
            batched_positions=positions,
            batched_scales=scales,
            batched_colors=self._colors(labels),
            flat_shading=True,
            lod="off",
            **_NO_SHADOW,
        )

    def _cylinders(
        self,
        name: str,
        centres: np.ndarray,
        radii: np.ndarray,
        heights: np.ndarray,
        labels: np.ndarray,
    ) -> Any:
        count = centres.shape[0]
        if count == 0:
            return None
        positions = np.column_stack([centres, heights / 2])
        scales = np.column_stack([radii, radii, heights])
        return self._scene.add_batched_meshes_simple(
            name,
            *_CYLINDER,
            batched_wxyzs=np.tile((1.0, 0.0, 0.0, 0.0), (count, 1)),
            batched_positions=positions,
            batched_scales=scales,
            batched_colors=self._colors(labels),
            lod="off",
            **_NO_SHADOW,
        )

    def _update_agents(self, snap: Any) -> None:
        cars = snap.box_is_agent
        people = snap.circle_is_agent
        count = (int(cars.sum()), int(people.sum()))
        if count != self._agent_count:
            self._agent_count = count
            self._replace_node(
                "cars",
                lambda: self._boxes(
                    "/agents/cars",
                    snap.box_centers_xy[cars],
                    snap.box_sizes_m[cars],
                    snap.box_angles_rad[cars],
                    snap.box_heights_m[cars],
                    snap.box_labels[cars],
                ),
            )
            self._replace_node(
                "people",
                lambda: self._cylinders(
                    "/agents/people",
                    snap.circle_centers_xy[people],
                    snap.circle_radii_m[people],
                    snap.circle_heights_m[people],
                    snap.circle_labels[people],
                ),
            )
            return
        if "cars" in self._scene_nodes:
            node = self._scene_nodes["cars"]
            node.batched_positions = np.column_stack(
                [snap.box_centers_xy[cars], snap.box_heights_m[cars] / 2]
            )
            node.batched_wxyzs = yaw_wxyz(snap.box_angles_rad[cars])
        if "people" in self._scene_nodes:
            self._scene_nodes["people"].batched_positions = np.column_stack(
                [snap.circle_centers_xy[people], snap.circle_heights_m[people] / 2]
            )

    def _update_trail(self, trail_xy: np.ndarray) -> None:
        if trail_xy.shape[0] < 2:
            if self._gui_trail.visible:
                self._gui_trail.visible = False
            return
        stride = max(1, math.ceil((trail_xy.shape[0] - 1) / TRAIL_MAX_SEGMENTS))
        points = trail_xy[::stride]
        if not np.array_equal(points[-1], trail_xy[-1]):
            points = np.vstack([points, trail_xy[-1:]])
        xyz = np.column_stack([points, np.full(points.shape[0], 0.03)]).astype(np.float32)
        segments = np.stack([xyz[:-1], xyz[1:]], axis=1)
        self._gui_trail.points = segments
        if not self._gui_trail.visible:
            self._gui_trail.visible = True
