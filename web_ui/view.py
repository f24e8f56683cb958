"""The viser driving view of one participant session.

``SessionView`` owns one ``viser.ViserServer`` on the loopback interface and draws the
road, the vehicles (one batched mesh for all of them), the blinking
indicators, one camera per client by the client's role, and a HUD. The session
runtime calls ``update(world, hud)`` from its own loop thread; viser runs
its own thread, so our state is guarded by a lock.

Roles (issue 14.1, 15.2): browsers never reach the viser port; they reach the
app's same-origin proxy (``server.api.view_proxy``), which checks the token
(or the admin) and opens the upstream connection on the path
``/tgld-view/{role}``. The role picks the client's camera: ``main`` is the
participant's chase camera, ``rear``/``left``/``right`` are the mirrors,
``spectator`` is a researcher watching. Only ``main`` clients count toward
starting or resuming a drive (``main_client_count``). A client that names no
role (a local process on the loopback port) gets the scene but no camera and
counts for nothing.

Each client is drawn on its own (viser's per-client scene): every client has
its own root frame ``WORLD_NODE`` holding its road and its vehicles (one
batched mesh of boxes for every body, cabin and lamp). The root is
placed at minus the HV's position (the *anchor*), so each camera stands
still in its own frame: a role's camera is a fixed pose relative to the HV
(``anchored_camera``), sent once, and a frame costs a client one root move
plus its boxes' positions, in one atomic message group. What the
client sees is the same as a camera that follows the HV through a fixed
world: every role's camera is a translation of the HV's position
(``role_camera``), and lights, fog and sky do not depend on where the world
sits. A client can be drawn at its own rate: the main view (and a
spectator) at every update (the render rate), the mirrors at ``mirror_hz``
(``MIRROR_HZ``, 10 Hz by default), each in its own phase (``MIRROR_PHASES``)
so that an update draws at most one of them, and the HUD's speed readout is
refreshed at ``HUD_SPEED_HZ``. Setting viser's camera every frame was
most of a frame's work (its setters recompute the orientation with numpy
and queue two messages per client per frame; measured with py-spy, see
docs/protocol_server.md, "Views").

The scene geometry is built by pure functions (``road_meshes``,
``vehicle_boxes``, ``vehicle_instances``, ``indicator_instances``, ``chase_camera``,
``anchored_camera``, ``hud_html``) beside the stateful class, so it can be tested without a
server. Frame: tgld x (along the road) is viser x, tgld y (lateral, +left)
is viser y, z is up.
"""

from __future__ import annotations

import html
import logging
import math
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import viser

from tgld.road import RAMP_LANE, Road
from tgld.sim import World
from tgld.vehicle import BLINKER_LEFT, BLINKER_RIGHT, ROLE_AV, ROLE_HV, ROLE_LV, ROLE_SV, Vehicle

logger = logging.getLogger(__name__)

ROLE_COLORS_RGB: dict[str, tuple[int, int, int]] = {
    ROLE_SV: (235, 90, 0),  # orange, as in the paper's Fig. 1
    ROLE_HV: (30, 100, 230),  # blue
    ROLE_AV: (140, 60, 200),  # purple
    ROLE_LV: (40, 170, 70),  # green
}
"""Body colour of each vehicle role (the paper's colours)."""
UNKNOWN_ROLE_RGB = (150, 150, 150)

BLINK_HZ = 1.5
"""Indicator blink frequency [Hz] (road rules ask for 1-2 Hz)."""
LAMP_LIT_RGB = (255, 190, 0)
LAMP_OFF_RGB = (70, 55, 30)

BODY_HEIGHT_M = 0.85
"""Height of the lower body box [m]."""
BODY_CLEARANCE_M = 0.3
"""Ground clearance under the body [m]."""
CABIN_HEIGHT_M = 0.55
"""Height of the cabin box on top of the body [m]."""
LAMP_SIZE_M = (0.35, 0.12, 0.22)
"""Indicator lamp box (length, width, height) [m]."""

ASPHALT_RGB = (70, 72, 78)
GRASS_RGB = (120, 150, 95)
MARKING_RGB = (245, 245, 245)
BARRIER_RGB = (170, 170, 165)
HARD_END_RGB = (220, 30, 30)

MARKING_WIDTH_M = 0.15
"""Width of a painted lane marking [m]."""
DASH_LENGTH_M = 6.0
"""Length of one dash of a broken lane line [m] (German motorway standard)."""
DASH_GAP_M = 12.0
"""Gap between two dashes [m]."""

CHASE_BACK_M = 15.0
"""Camera distance behind the HV's centre [m]."""
CHASE_HEIGHT_M = 5.5
"""Camera height above the road [m]."""
CHASE_AHEAD_M = 30.0
"""Distance ahead of the HV the camera looks at [m]."""
CHASE_LOOK_HEIGHT_M = 0.8
"""Height of the point the chase camera looks at [m]."""
CAMERA_NEAR_M = 0.5
"""Near clip plane [m]; far larger than viser's 0.01 so distant markings do not z-fight."""
CAMERA_FAR_M = 1500.0
"""Far clip plane [m]."""

SKY_TOP_RGB = (120, 170, 225)
SKY_HORIZON_RGB = (215, 228, 240)

DEFAULT_INSTRUCTIONS = "↑ / W accelerate · ↓ / S brake · ← → / A D change lane"


def sky_image(height_px: int = 64) -> np.ndarray:
    """A vertical sky gradient (height_px, 2, 3) uint8, blue at the top, pale at the horizon."""
    f = np.linspace(0.0, 1.0, height_px)[:, None]
    rgb = (1.0 - f) * np.array(SKY_TOP_RGB) + f * np.array(SKY_HORIZON_RGB)
    return np.repeat(rgb[:, None, :], 2, axis=1).round().astype(np.uint8)


@dataclass(frozen=True, slots=True)
class FlatMesh:
    """A triangle mesh of one colour: vertices (V, 3) [m] and faces (F, 3)."""

    vertices: np.ndarray
    faces: np.ndarray
    color_rgb: tuple[int, int, int]


def _boxes_mesh(boxes: Sequence[tuple[float, float, float, float, float, float]], color_rgb) -> FlatMesh:
    """Axis-aligned boxes given as (x0, x1, y0, y1, z0, z1) [m], merged into one mesh."""
    corners = np.array(
        [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], dtype=np.float64
    )
    # Outward winding, so the default front-face culling keeps the visible side.
    quads = np.array([[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [2, 3, 7, 6], [1, 2, 6, 5], [3, 0, 4, 7]])
    tri = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    verts, faces = [], []
    for i, (x0, x1, y0, y1, z0, z1) in enumerate(boxes):
        lo = np.array([x0, y0, z0])
        hi = np.array([x1, y1, z1])
        verts.append(lo + corners * (hi - lo))
        faces.append(tri + 8 * i)
    return FlatMesh(np.concatenate(verts).astype(np.float32), np.concatenate(faces).astype(np.uint32), color_rgb)


def _dashes(x0_m: float, x1_m: float) -> list[tuple[float, float]]:
    """(start, end) of the dashes of a broken line from ``x0_m`` to ``x1_m`` [m]."""
    out = []
    x = x0_m
    while x < x1_m:
        out.append((x, min(x + DASH_LENGTH_M, x1_m)))
        x += DASH_LENGTH_M + DASH_GAP_M
    return out


def road_meshes(road: Road) -> dict[str, FlatMesh]:
    """Static road geometry: ground, asphalt, markings, barrier and the ramp's hard end.

    Keys are scene node names. Lane ``k``'s centre is at y = k * lane_width_m,
    so lane boundaries sit at half-lane offsets.
    """
    w = road.lane_width_m
    n = road.n_mainline_lanes
    length = road.length_m
    half = 0.5 * MARKING_WIDTH_M
    top_y = (n + 0.5) * w  # left edge of the mainline
    main_right_y = 0.5 * w  # boundary between the ramp and lane 1
    ramp_right_y = -0.5 * w

    ground = _boxes_mesh([(-200.0, length + 400.0, -60.0, top_y + 60.0, -0.3, -0.05)], GRASS_RGB)
    asphalt = _boxes_mesh(
        [
            (0.0, length + 300.0, main_right_y, top_y, -0.05, 0.0),
            (road.ramp_start_m, road.ramp_end_m, ramp_right_y, main_right_y, -0.05, 0.0),
        ],
        ASPHALT_RGB,
    )

    z0, z1 = 0.0, 0.02  # paint sits just above the asphalt
    marks: list[tuple[float, float, float, float, float, float]] = []

    def solid(x0: float, x1: float, y: float) -> None:
        marks.append((x0, x1, y - half, y + half, z0, z1))

    def broken(x0: float, x1: float, y: float) -> None:
        for a, b in _dashes(x0, x1):
            marks.append((a, b, y - half, y + half, z0, z1))

    solid(0.0, length + 300.0, top_y - 0.3)  # left edge line, inset from the asphalt edge
    for k in range(1, n):  # broken lines between mainline lanes
        broken(0.0, length + 300.0, (k + 0.5) * w)
    # Right edge of lane 1: solid beside the barrier and after the ramp's end, broken along the merge area.
    solid(0.0, road.merge_start_m, main_right_y)
    broken(road.merge_start_m, road.ramp_end_m, main_right_y)
    solid(road.ramp_end_m, length + 300.0, main_right_y + 0.3)
    solid(road.ramp_start_m, road.ramp_end_m, ramp_right_y + 0.3)  # right edge of the ramp
    markings = _boxes_mesh(marks, MARKING_RGB)

    meshes = {"/road/ground": ground, "/road/asphalt": asphalt, "/road/markings": markings}
    if road.merge_start_m > road.ramp_start_m:
        # Before the merge area a barrier separates the ramp from lane 1.
        meshes["/road/barrier"] = _boxes_mesh(
            [(road.ramp_start_m, road.merge_start_m, main_right_y - 0.25, main_right_y + 0.25, 0.0, 0.9)], BARRIER_RGB
        )
    meshes["/road/hard_end"] = _boxes_mesh(
        [(road.ramp_end_m, road.ramp_end_m + 1.0, ramp_right_y - 0.5, main_right_y - 0.1, 0.0, 1.4)], HARD_END_RGB
    )
    return meshes


@dataclass(frozen=True, slots=True)
class Instances:
    """Per-instance arrays of one batched mesh of unit cubes."""

    positions_m: np.ndarray
    """Centres (N, 3) [m]."""
    wxyzs: np.ndarray
    """Orientations (N, 4)."""
    scales_m: np.ndarray
    """Box sizes (N, 3): length, width, height [m]."""
    colors_rgb: np.ndarray
    """Colours (N, 3), uint8."""


def blink_on(t_s: float) -> bool:
    """Whether a blinking indicator is lit at world time ``t_s`` [s] (``BLINK_HZ``, 50 % duty)."""
    return (t_s * BLINK_HZ) % 1.0 < 0.5


_LAMPS = ((BLINKER_LEFT, 1.0, 1.0), (BLINKER_LEFT, -1.0, 1.0), (BLINKER_RIGHT, 1.0, -1.0), (BLINKER_RIGHT, -1.0, -1.0))
"""A vehicle's four lamps: (side, +1 front / -1 rear, +1 left / -1 right): front-left, rear-left, front-right,
rear-right."""
_BODY_Z_M = BODY_CLEARANCE_M + 0.5 * BODY_HEIGHT_M
_CABIN_Z_M = BODY_CLEARANCE_M + BODY_HEIGHT_M + 0.5 * CABIN_HEIGHT_M
_LAMP_Z_M = BODY_CLEARANCE_M + 0.7 * BODY_HEIGHT_M


def vehicle_boxes(vehicles: Sequence[Vehicle], t_s: float) -> Instances:
    """Every box the vehicles are drawn with, as one batched mesh of unit cubes.

    Rows: the ``n`` bodies (row i is vehicle i), then the ``n`` cabins, then
    four indicator lamps per vehicle (row ``2n + 4i + k``: vehicle i's
    front-left, rear-left, front-right, rear-right). Each body has the
    vehicle's real length and width and its role colour; the cabin is a
    narrower, shorter box in a darker shade, a little behind the centre as on
    a real car, so the front of a car reads at a glance. Lamps sit flush with
    the sides, so a lamp is seen from behind and beside; one is lit when the
    vehicle's blinker points to its side and the blink phase at ``t_s`` is
    on, else it shows its dark off colour. One mesh for all, so a frame moves
    every box with one message. Plain Python over the few vehicles of a
    scene: five times faster than numpy on arrays this small, and this runs
    at every frame.
    """
    n = len(vehicles)
    lit = blink_on(t_s)
    pos: list[tuple[float, float, float]] = [(0.0, 0.0, 0.0)] * (6 * n)
    quat: list[tuple[float, float, float, float]] = [(1.0, 0.0, 0.0, 0.0)] * (6 * n)
    size: list[tuple[float, float, float]] = [LAMP_SIZE_M] * (6 * n)
    rgb: list[tuple[int, int, int]] = [LAMP_OFF_RGB] * (6 * n)
    for i, v in enumerate(vehicles):
        h = v.heading_rad
        c, s = math.cos(h), math.sin(h)
        q = (math.cos(0.5 * h), 0.0, 0.0, math.sin(0.5 * h))  # a rotation by h about +z
        x, y, length, width = v.x_m, v.y_m, v.length_m, v.width_m
        body = ROLE_COLORS_RGB.get(v.role, UNKNOWN_ROLE_RGB)
        back = -0.1 * length
        pos[i], quat[i], size[i], rgb[i] = (x, y, _BODY_Z_M), q, (length, width, BODY_HEIGHT_M), body
        pos[n + i], quat[n + i] = (x + back * c, y + back * s, _CABIN_Z_M), q
        size[n + i] = (0.5 * length, 0.85 * width, CABIN_HEIGHT_M)
        rgb[n + i] = (round(0.55 * body[0]), round(0.55 * body[1]), round(0.55 * body[2]))
        dx, dy = 0.5 * length - 0.5 * LAMP_SIZE_M[0], 0.5 * width
        for k, (side, front, left) in enumerate(_LAMPS):
            lx, ly = front * dx, left * dy
            j = 2 * n + 4 * i + k
            pos[j], quat[j] = (x + lx * c - ly * s, y + lx * s + ly * c, _LAMP_Z_M), q
            if lit and v.blinker == side:
                rgb[j] = LAMP_LIT_RGB
    return Instances(
        positions_m=np.array(pos, dtype=np.float32).reshape(6 * n, 3),
        wxyzs=np.array(quat, dtype=np.float32).reshape(6 * n, 4),
        scales_m=np.array(size, dtype=np.float32).reshape(6 * n, 3),
        colors_rgb=np.array(rgb, dtype=np.uint8).reshape(6 * n, 3),
    )


def _rows(inst: Instances, start: int, stop: int) -> Instances:
    return Instances(
        inst.positions_m[start:stop], inst.wxyzs[start:stop], inst.scales_m[start:stop], inst.colors_rgb[start:stop]
    )


def vehicle_instances(vehicles: Sequence[Vehicle]) -> Instances:
    """The bodies and cabins of ``vehicle_boxes``: bodies first (instance i is vehicle i), then cabins."""
    return _rows(vehicle_boxes(vehicles, 0.0), 0, 2 * len(vehicles))


def indicator_instances(vehicles: Sequence[Vehicle], t_s: float) -> Instances:
    """The indicator lamps of ``vehicle_boxes``: four per vehicle (front-left, rear-left, front-right,
    rear-right), lit by the vehicle's blinker and the blink phase at ``t_s``."""
    return _rows(vehicle_boxes(vehicles, t_s), 2 * len(vehicles), 6 * len(vehicles))


def chase_camera(hv: Vehicle) -> tuple[np.ndarray, np.ndarray]:
    """Camera (position, look_at) [m] behind and above the HV, looking down the road.

    The camera follows the road direction, not the HV's heading, so a lane
    change does not swing the whole view.
    """
    position = np.array([hv.x_m - CHASE_BACK_M, hv.y_m, CHASE_HEIGHT_M])
    look_at = np.array([hv.x_m + CHASE_AHEAD_M, hv.y_m, CHASE_LOOK_HEIGHT_M])
    return position, look_at


MAIN_ROLE = "main"
"""The participant's own driving view: the one that counts toward starting or resuming a drive."""
SPECTATOR_ROLE = "spectator"
"""A researcher watching the session (the admin's proxy route); sees the main view, counts for nothing."""
MIRROR_ROLES = ("rear", "left", "right")
"""The participant's mirrors (issue 14.1)."""
PARTICIPANT_ROLES = (MAIN_ROLE, *MIRROR_ROLES)
"""Roles the participant's token opens."""
VIEW_ROLES = (*PARTICIPANT_ROLES, SPECTATOR_ROLE)
"""Every role a view client can have."""
WORLD_NODE = "/world"
"""Each client's root frame: its road and vehicles are its children, placed at minus the client's anchor."""
ROLE_PATH_PREFIX = "/tgld-view/"
"""The proxy opens its upstream connection on ``ROLE_PATH_PREFIX + role``; the view reads the role from it."""
VIEW_HOST = "127.0.0.1"
"""Views bind the loopback interface only: the app's proxy is the only way in."""
MIRROR_HZ = 10.0
"""Rate the mirrors are drawn at [Hz] (their cars and camera together). Our choice, the paper had no
mirrors: 10 Hz still shows a car's approach smoothly in a small image (the SV closes at a few m/s),
and it costs a sixth of drawing them at the 60 Hz render rate. The main view keeps the render rate."""


@dataclass(frozen=True, slots=True)
class CameraPose:
    """One client's camera: where it is, where it looks, and its vertical field of view."""

    position_m: np.ndarray
    look_at_m: np.ndarray
    fov_v_rad: float
    """Vertical field of view [rad]."""


@dataclass(frozen=True, slots=True)
class RoleSpec:
    """How a role's view is framed: its vertical field of view and the aspect its iframe is drawn at.

    The aspect is the CSS ``aspect-ratio`` of the role's iframe in
    ``web_ui/static/participant.css`` (``#view-rear`` and so on); the
    geometry check ``in_view`` uses it.
    """

    fov_v_deg: float
    aspect: float
    """Width / height of the drawn image [-]; the main view's depends on the window (16:9 assumed)."""


MAIN_FOV_V_DEG = 75.0
"""The chase camera's vertical field of view [deg]: viser's default, set explicitly so the geometry is known."""
MIRROR_EYE_HEIGHT_M = 1.2
"""Height of the mirrors' eye point [m] (a driver's eye in a saloon car)."""
REAR_LOOK_BACK_M = 60.0
"""The rear-view mirror looks at a point this far behind the HV [m], straight back along the road."""
SIDE_MIRROR_YAW_DEG = 14.0
"""The side mirrors look back and outward by this angle from the road's direction [deg]
(a side mirror is set so the own car's flank just leaves the image)."""
ROLE_SPECS: dict[str, RoleSpec] = {
    MAIN_ROLE: RoleSpec(fov_v_deg=MAIN_FOV_V_DEG, aspect=16 / 9),
    SPECTATOR_ROLE: RoleSpec(fov_v_deg=MAIN_FOV_V_DEG, aspect=16 / 9),
    # Our choice (the paper drove a 360-degree simulator and has no mirrors): a wide, flat
    # interior mirror and two side mirrors; the image is flipped left-right by the page's CSS,
    # as a real mirror shows it.
    "rear": RoleSpec(fov_v_deg=16.0, aspect=3.6),
    "left": RoleSpec(fov_v_deg=32.0, aspect=1.5),
    "right": RoleSpec(fov_v_deg=32.0, aspect=1.5),
}
"""Field of view and drawn aspect of each role."""


def role_camera(role: str, hv: Vehicle) -> CameraPose:
    """The camera of a client of ``role`` for the HV ``hv`` (mirrors look backward from the HV).

    Like the chase camera, the mirrors follow the road's direction rather
    than the HV's heading (the heading changes by a few degrees in a lane
    change; a mirror that swings with it would lose the car it shows).
    """
    spec = ROLE_SPECS[role]
    fov = math.radians(spec.fov_v_deg)
    if role in (MAIN_ROLE, SPECTATOR_ROLE):
        position, look_at = chase_camera(hv)
        return CameraPose(position, look_at, fov)
    if role == "rear":
        eye = np.array([hv.x_m, hv.y_m, MIRROR_EYE_HEIGHT_M + 0.1])
        return CameraPose(eye, np.array([hv.x_m - REAR_LOOK_BACK_M, hv.y_m, 1.0]), fov)
    side = 1.0 if role == "left" else -1.0  # tgld y is +left
    eye = np.array([hv.x_m + 0.25 * hv.length_m, hv.y_m + side * (0.5 * hv.width_m + 0.15), MIRROR_EYE_HEIGHT_M])
    yaw = math.radians(SIDE_MIRROR_YAW_DEG)
    back = np.array([-math.cos(yaw), side * math.sin(yaw), 0.0])
    look_at = eye + 40.0 * back
    look_at[2] = 0.9
    return CameraPose(eye, look_at, fov)


def hv_anchor_m(hv: Vehicle) -> np.ndarray:
    """Where a client's world is anchored: the HV's position on the road plane (x, y, 0) [m].

    The client's root frame ``WORLD_NODE`` sits at minus this point, so the
    HV stays near the origin of what the client draws.
    """
    return np.array([hv.x_m, hv.y_m, 0.0])


def anchored_camera(role: str, hv: Vehicle) -> CameraPose:
    """The camera of ``role`` relative to the anchor ``hv_anchor_m(hv)``: ``role_camera`` minus the anchor.

    Every role's camera is the HV's position plus an offset that depends only
    on the HV's size (``role_camera``), so this pose is the same at every
    moment of a drive: it is sent to a client once, and the world moves
    under it (the root frame at minus the anchor) instead.
    """
    return role_camera(role, hv._replace(x_m=0.0, y_m=0.0))


def in_view(pose: CameraPose, aspect: float, point_m: np.ndarray, near_m: float = CAMERA_NEAR_M) -> bool:
    """Whether ``point_m`` projects inside the image of a camera at ``pose`` drawn at ``aspect``.

    A pinhole camera with +z up: the point must be in front of the near
    plane and within half the vertical and horizontal fields of view.
    Occlusion by other cars is not checked.
    """
    forward = pose.look_at_m - pose.position_m
    forward = forward / np.linalg.norm(forward)
    right = np.cross(forward, np.array([0.0, 0.0, 1.0]))
    right = right / np.linalg.norm(right)
    up = np.cross(right, forward)
    d = np.asarray(point_m, dtype=np.float64) - pose.position_m
    z = float(d @ forward)
    if z <= near_m:
        return False
    tan_v = math.tan(0.5 * pose.fov_v_rad)
    return abs(float(d @ up)) / z <= tan_v and abs(float(d @ right)) / z <= tan_v * aspect


def role_of_path(path: str) -> str | None:
    """The role an upstream connection's request path names (``/tgld-view/main``); None for any other path."""
    if not path.startswith(ROLE_PATH_PREFIX):
        return None
    role = path[len(ROLE_PATH_PREFIX) :].partition("?")[0].strip("/")
    return role if role in VIEW_ROLES else None


def frame_due(drawn_t_s: float | None, t_s: float, rate_hz: float | None, phase: float = 0.0) -> bool:
    """Whether a client drawn last at world time ``drawn_t_s`` [s] is drawn again at ``t_s``.

    ``rate_hz`` None: at every update. Otherwise world time is cut into slots of ``1 / rate_hz``,
    shifted by ``phase`` (a fraction of a slot), and a client is drawn at the first update of each
    slot: so clients at one rate with different phases are drawn at different updates. A replay that
    seeks back is drawn at once.
    """
    if rate_hz is None or drawn_t_s is None or t_s < drawn_t_s:
        return True
    # 1e-9: a slot boundary reached by adding the tick period (0.1 = 6 / 60) counts as reached.
    return math.floor(t_s * rate_hz + phase + 1e-9) > math.floor(drawn_t_s * rate_hz + phase + 1e-9)


MIRROR_PHASES: dict[str, float] = {"rear": 0.0, "left": 1.0 / 3.0, "right": 2.0 / 3.0}
"""Each mirror's phase in its drawing slots (``frame_due``): the three are drawn at different updates, so
an update draws the main view and at most one mirror (at 10 Hz mirrors and a 60 Hz render rate), and no
update carries the work of four clients at once. The mirrors' rate is unchanged."""


def find_role(vehicles: Sequence[Vehicle], role: str) -> Vehicle | None:
    """The first vehicle of ``role``, or None."""
    for v in vehicles:
        if v.role == role:
            return v
    return None


PHASE_LABELS = {
    "ready": "Get ready",
    "driving": "Drive",
    "paused": "Paused",
    "pull_over": "Pulling over",
    "trial_end": "Trial finished",
    "done": "All done",
}
"""What the participant reads for each runtime phase."""
PHASE_MESSAGES = {
    "pull_over": "Trial over: your car brakes to a stop",
    "paused": "Paused: reconnecting to the server",
}
"""A notice shown in a phase when the runtime gives no message of its own."""


HUD_SPEED_HZ = 10.0
"""Rate the HUD's speed readout is refreshed at [Hz] when nothing else on the HUD changed. Our choice: a
car's speedometer display updates a few times a second, a number that changes at 60 Hz cannot be read,
and each refresh is one more message to the main view. Any other change to the HUD is sent at once."""

_HUD_OPEN = '<div style="font-family: system-ui, sans-serif; line-height: 1.3">'


def hud_speed_html(speed_mps: float) -> str:
    """The HUD's speed readout: km/h, then m/s."""
    return (
        f'<div class="tgld-speed" style="font-size: 2.2em; font-weight: 700">{speed_mps * 3.6:.0f} km/h</div>'
        f'<div class="tgld-speed-mps" style="opacity: 0.75">{speed_mps:.1f} m/s</div>'
    )


def hud_html(vehicles: Sequence[Vehicle], hud: Mapping[str, object]) -> str:
    """HTML of the HUD: HV speed in km/h and m/s (``hud_speed_html``), then ``hud_body_html``."""
    hv = find_role(vehicles, ROLE_HV)
    return _HUD_OPEN + hud_speed_html(hv.speed_mps if hv is not None else 0.0) + hud_body_html(vehicles, hud)


def hud_body_html(vehicles: Sequence[Vehicle], hud: Mapping[str, object]) -> str:
    """The HUD below the speed: trial and phase text, a notice, the SV's signal, instructions (closes the HUD).

    ``hud`` keys (all optional): ``trial`` (text such as "Trial 2 of 6"; else
    built from ``trial_index``, counted from 0, and ``n_trials``), ``phase``
    (a runtime phase, shown by its label), ``message`` (a notice) and
    ``instructions`` (replaces the default key help). Text is escaped. The
    condition is never shown: participants stay blind to it.
    """
    sv = find_role(vehicles, ROLE_SV)

    def text(value: object) -> str:
        return html.escape(str(value)) if value not in (None, "") else ""

    trial = text(hud.get("trial"))
    index, n_trials = hud.get("trial_index"), hud.get("n_trials")
    if not trial and isinstance(index, int):
        trial = f"Trial {index + 1}" + (f" of {n_trials}" if isinstance(n_trials, int) else "")
    phase_key = hud.get("phase")
    phase = text(PHASE_LABELS.get(phase_key, phase_key) if isinstance(phase_key, str) else phase_key)
    message = text(hud.get("message") or (PHASE_MESSAGES.get(phase_key) if isinstance(phase_key, str) else None))

    parts = []
    if trial or phase:
        title = " · ".join(p for p in (trial, phase) if p)
        parts.append(f'<div class="tgld-phase" style="margin-top: 0.4em; font-weight: 600">{title}</div>')
    if message:
        parts.append(f'<div style="margin-top: 0.3em; color: #b45309; font-weight: 600">{message}</div>')
    if sv is not None and sv.blinker == BLINKER_LEFT and sv.lane == RAMP_LANE:
        parts.append('<div style="margin-top: 0.3em; color: #c2410c">Orange car signals to merge</div>')
    instructions = text(hud.get("instructions")) or html.escape(DEFAULT_INSTRUCTIONS)
    parts.append(f'<div style="margin-top: 0.4em; font-size: 0.85em; opacity: 0.8">{instructions}</div>')
    parts.append("</div>")
    return "".join(parts)


_UNIT_CUBE_VERTICES = np.array(
    [[-0.5, -0.5, -0.5], [0.5, -0.5, -0.5], [0.5, 0.5, -0.5], [-0.5, 0.5, -0.5],
     [-0.5, -0.5, 0.5], [0.5, -0.5, 0.5], [0.5, 0.5, 0.5], [-0.5, 0.5, 0.5]],
    dtype=np.float32,
)  # fmt: skip
_UNIT_CUBE_FACES = _boxes_mesh([(0, 1, 0, 1, 0, 1)], (0, 0, 0)).faces


@dataclass(slots=True)
class _ClientDrawing:
    """What the view keeps per connected client."""

    role: str | None
    """The role its connection named (None: none)."""
    root: viser.FrameHandle | None = None
    """Its root frame ``WORLD_NODE`` with its road (None before its scene is built)."""
    anchor_m: np.ndarray | None = None
    """The anchor of its last drawing (``hv_anchor_m``; the root sits at minus it) [m]."""
    boxes: viser.BatchedMeshHandle | None = None
    """Its own batched mesh of every vehicle box (``vehicle_boxes``; None before its first drawing)."""
    n_vehicles: int = -1
    """Vehicles its mesh holds (a changed count makes a new mesh)."""
    drawn_boxes: Instances | None = None
    """The boxes of its last drawing."""
    camera: CameraPose | None = None
    """The anchored camera last sent to it (None: send it at the next drawing)."""
    camera_key: tuple[float, float] | None = None
    """The HV's (length, width) [m] that camera was made for."""
    drawn_t_s: float | None = None
    """World time of its last drawing [s]."""
    hud: viser.GuiHtmlHandle | None = None
    """Its HUD (main and spectator clients)."""
    hud_body: str | None = None
    """The ``hud_body_html`` its HUD last got."""
    hud_t_s: float | None = None
    """World time its HUD was last sent at [s]."""


class SessionView:
    """One viser scene for one participant session.

    Starts its own ``viser.ViserServer`` on the loopback interface
    (``VIEW_HOST``; viser itself would bind 0.0.0.0). ``port`` 0 takes a free
    port; a busy port silently moves to the next one, so always read
    ``.port``. Each client's camera and HUD follow its role, which the app's
    proxy names in the upstream path (``role_of_path``); mirror clients are
    drawn at ``mirror_hz`` (None: at every update, as the main view).
    """

    def __init__(self, road: Road, host: str = VIEW_HOST, port: int = 0, mirror_hz: float | None = MIRROR_HZ) -> None:
        if host not in ("127.0.0.1", "::1", "localhost"):
            raise ValueError(f"a session view binds the loopback interface only, not {host!r} (the app proxies it)")
        if mirror_hz is not None and not (math.isfinite(mirror_hz) and mirror_hz > 0.0):
            raise ValueError(f"mirror_hz must be a positive rate [Hz] or None, got {mirror_hz!r}")
        self._road = road
        self._road_meshes = road_meshes(road)
        """The road, drawn under each client's root frame."""
        self.mirror_hz = mirror_hz
        """Rate the mirror clients are drawn at [Hz] (None: every update)."""
        self._lock = threading.Lock()
        self._closed = False
        self._world: World | None = None
        self._boxes: Instances | None = None
        """The vehicle boxes of ``_world``, for a client that connects between updates."""
        self._hud_content = ""
        self._hud_body = ""
        self._clients: dict[int, _ClientDrawing] = {}
        """Each connected client's role and drawing."""
        self.main_connects = 0
        """Main-role clients connected so far (a monotone count)."""
        self.client_frames = 0
        """Client drawings sent so far (one per client per frame it was drawn in): the view's work."""
        self.camera_sends = 0
        """Camera poses sent to clients so far (a client's first drawing, and after its camera was moved)."""

        self._server = viser.ViserServer(host=host, port=port, verbose=False)
        self.port: int = self._server.get_port()
        """The port viser really listens on."""
        self.host = host
        self._server.gui.configure_theme(
            control_layout="floating", control_width="medium", show_logo=False, show_share_button=False
        )
        scene = self._server.scene
        scene.set_up_direction("+z")
        # Our own lights: the chase camera sees the cars' rear faces, which
        # viser's default lights leave dark. A sun from behind and above plus
        # sky fill keeps every face near its role colour. No shadows: they
        # cost a lot under software rendering and add little to a flat road.
        # The lights are shared and stay put while each client's world moves
        # under its camera: ambient and hemisphere light do not depend on
        # position, and a directional light only on its direction.
        scene.configure_default_lights(enabled=False, cast_shadow=False)
        scene.add_light_ambient("/lights/ambient", intensity=0.9)
        scene.add_light_hemisphere(
            "/lights/sky", sky_color=(235, 242, 255), ground_color=(150, 150, 140), intensity=0.8
        )
        scene.add_light_directional("/lights/sun", intensity=1.6, position=(-60.0, 25.0, 100.0))
        # No environment map: viser's default one washes the role colours out,
        # and it loads asynchronously, so the first frames would look different.
        scene.configure_environment_map(None)
        scene.set_background_image(sky_image())
        scene.configure_fog(250.0, 900.0, color=SKY_HORIZON_RGB)
        # Where a client's camera starts before its first drawing: the chase camera's anchored pose
        # (the same for every HV), over a world not yet moved.
        self._server.initial_camera.position = (-CHASE_BACK_M, 0.0, CHASE_HEIGHT_M)
        self._server.initial_camera.look_at = (CHASE_AHEAD_M, 0.0, CHASE_LOOK_HEIGHT_M)
        self._server.on_client_connect(self._on_client_connect)
        self._server.on_client_disconnect(self._on_client_disconnect)
        logger.info("session view listening on %s:%d", host, self.port)

    @property
    def server(self) -> viser.ViserServer:
        """The underlying viser server."""
        return self._server

    @property
    def hud_content(self) -> str:
        """The HUD HTML last sent."""
        return self._hud_content

    def client_count(self) -> int:
        """Number of browsers connected to this view, whatever their role."""
        return len(self._server.get_clients())

    def main_client_count(self) -> int:
        """Clients of the participant's main view: the only ones that start or resume a drive."""
        return self.role_count(MAIN_ROLE)

    def role_count(self, role: str | None) -> int:
        """Connected clients of ``role`` (None: clients that named no role)."""
        with self._lock:
            return sum(1 for d in self._clients.values() if d.role == role)

    def client_role(self, client_id: int) -> str | None:
        """The role of a connected client (None: it named none, or it is not connected)."""
        with self._lock:
            d = self._clients.get(client_id)
            return d.role if d is not None else None

    def client_boxes(self, client_id: int) -> viser.BatchedMeshHandle | None:
        """The batched vehicle mesh of a connected client (rows as ``vehicle_boxes``; None before its first
        drawing)."""
        with self._lock:
            d = self._clients.get(client_id)
            return d.boxes if d is not None else None

    def _request_path(self, client_id: int) -> str:
        # viser 1.1.1 (pinned) hands connect callbacks a client handle without its request; the
        # websocket server keeps the live connection, whose handshake request carries the path.
        conn = self._server._websock_server._live_connections.get(client_id)
        return conn.request.path if conn is not None and conn.request is not None else ""

    def client_hud(self, client_id: int) -> str | None:
        """The HUD HTML a connected client last got (None: it has no HUD)."""
        with self._lock:
            d = self._clients.get(client_id)
            return d.hud.content if d is not None and d.hud is not None else None

    def client_anchor_m(self, client_id: int) -> np.ndarray | None:
        """The anchor of a client's last drawing (its root frame sits at minus it; None: not drawn yet).

        A client's camera in road coordinates is its viser camera plus this point.
        """
        with self._lock:
            d = self._clients.get(client_id)
            return None if d is None or d.anchor_m is None else d.anchor_m.copy()

    def _on_client_connect(self, client: viser.ClientHandle) -> None:
        # Runs on viser's thread pool: read the world under the lock.
        role = role_of_path(self._request_path(client.client_id))
        with self._lock:
            if self._closed:
                return
            drawing = _ClientDrawing(role)
            self._clients[client.client_id] = drawing
            if role == MAIN_ROLE:
                self.main_connects += 1
            if role is not None:
                client.camera.near = CAMERA_NEAR_M
                client.camera.far = CAMERA_FAR_M
                client.camera.fov = math.radians(ROLE_SPECS[role].fov_v_deg)
                client.camera.on_update(lambda camera: self._on_camera_report(drawing, camera))
            if role in (MAIN_ROLE, SPECTATOR_ROLE):
                drawing.hud = client.gui.add_html(self._hud_content or hud_html((), {}))
            with client.atomic():
                self._create_client_scene(client, drawing)
                if self._world is not None and self._boxes is not None:
                    # A paused drive sends no updates: the new client sees the world as it stands.
                    self._draw(client, drawing, self._world, self._boxes)

    def _on_camera_report(self, drawing: _ClientDrawing, camera: viser.CameraHandle) -> None:
        # The browser reports its camera when it moves (a drag in the main view, a resize). The camera
        # is sent only once, so one the participant moved is sent again at the next drawing, as when
        # every frame set it. Runs on viser's thread pool; under the lock, so a drawing that is sending
        # the camera right now cannot overwrite the mark.
        with self._lock:
            sent = drawing.camera
            if sent is not None and not (
                np.allclose(camera.position, sent.position_m, atol=1e-3)
                and np.allclose(camera.look_at, sent.look_at_m, atol=1e-3)
            ):
                drawing.camera = None

    def _on_client_disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            self._clients.pop(client.client_id, None)

    def _create_client_scene(self, client: viser.ClientHandle, drawing: _ClientDrawing) -> None:
        """A client's root frame and its road under it (viser's per-client scene)."""
        scene = client.scene
        drawing.root = scene.add_frame(WORLD_NODE, show_axes=False)
        for name, mesh in self._road_meshes.items():
            scene.add_mesh_simple(
                WORLD_NODE + name,
                mesh.vertices,
                mesh.faces,
                color=mesh.color_rgb,
                flat_shading=True,
                cast_shadow=False,
                receive_shadow=False,
            )

    def _set_camera(self, client: viser.ClientHandle, drawing: _ClientDrawing, hv: Vehicle) -> None:
        """Send a client its role's anchored camera if it has not got it (the first drawing, or it moved)."""
        assert drawing.role is not None
        # The anchored camera depends on the HV's size only (``anchored_camera``).
        key = (hv.length_m, hv.width_m)
        if drawing.camera is not None and drawing.camera_key == key:
            return
        pose = anchored_camera(drawing.role, hv)
        client.camera.up_direction = (0.0, 0.0, 1.0)
        client.camera.fov = pose.fov_v_rad  # sent only when it changes
        client.camera.position = pose.position_m
        # look_at last: setting position shifts look_at along with it.
        client.camera.look_at = pose.look_at_m
        drawing.camera, drawing.camera_key = pose, key
        self.camera_sends += 1

    def _draw(self, client: viser.ClientHandle, drawing: _ClientDrawing, world: World, boxes: Instances) -> None:
        """Draw ``world`` for one client: its root's place and its vehicle boxes (inside its atomic group)."""
        n = len(world.vehicles)
        if drawing.boxes is None or drawing.n_vehicles != n:
            drawing.boxes = self._create_vehicle_mesh(client, boxes)
            drawing.n_vehicles = n
        else:
            mesh, last = drawing.boxes, drawing.drawn_boxes
            mesh.batched_positions = boxes.positions_m
            # Headings and lamp colours change seldom (a lane change, a blink): compared here as bytes,
            # ten times cheaper than viser's own cast-and-compare on assignment.
            if last is None or last.wxyzs.tobytes() != boxes.wxyzs.tobytes():
                mesh.batched_wxyzs = boxes.wxyzs
            if last is None or last.colors_rgb.tobytes() != boxes.colors_rgb.tobytes():
                mesh.batched_colors = boxes.colors_rgb
        drawing.drawn_boxes = boxes
        hv = find_role(world.vehicles, ROLE_HV)
        if hv is not None:
            anchor = hv_anchor_m(hv)
            assert drawing.root is not None
            drawing.root.position = -anchor
            drawing.anchor_m = anchor
            if drawing.role is not None:
                self._set_camera(client, drawing, hv)
        if (
            drawing.hud is not None
            and drawing.hud.content != self._hud_content
            and (drawing.hud_body != self._hud_body or frame_due(drawing.hud_t_s, world.t_s, HUD_SPEED_HZ))
        ):
            # The speed alone is refreshed at HUD_SPEED_HZ; anything else at once, with the speed as it is.
            drawing.hud.content = self._hud_content
            drawing.hud_body, drawing.hud_t_s = self._hud_body, world.t_s
        drawing.drawn_t_s = world.t_s
        self.client_frames += 1

    def update(self, world: World, hud: Mapping[str, object] | None = None) -> None:
        """Draw ``world`` and the HUD. Thread-safe; call at up to the render rate.

        Every client but a mirror is drawn at each call; a mirror once ``1 / mirror_hz`` of world time
        has passed since its last drawing (``frame_due``).
        """
        hud = hud or {}
        vehicles = world.vehicles
        boxes = vehicle_boxes(vehicles, world.t_s)
        hv = find_role(vehicles, ROLE_HV)
        body = hud_body_html(vehicles, hud)
        content = _HUD_OPEN + hud_speed_html(hv.speed_mps if hv is not None else 0.0) + body
        with self._lock:
            if self._closed:
                return
            self._world = world
            self._boxes = boxes
            self._hud_content, self._hud_body = content, body
            clients = self._server.get_clients()
            for cid, drawing in self._clients.items():
                client = clients.get(cid)
                if client is None or drawing.root is None:
                    continue
                rate_hz = self.mirror_hz if drawing.role in MIRROR_ROLES else None
                phase = MIRROR_PHASES.get(drawing.role, 0.0) if drawing.role is not None else 0.0
                if not frame_due(drawing.drawn_t_s, world.t_s, rate_hz, phase):
                    continue
                with client.atomic():
                    self._draw(client, drawing, world, boxes)

    @staticmethod
    def _create_vehicle_mesh(client: viser.ClientHandle, boxes: Instances) -> viser.BatchedMeshHandle:
        # A client's own node (viser's per-client scene), under its root frame; a changed vehicle count
        # needs new instance buffers, so the node is replaced (same name).
        return client.scene.add_batched_meshes_simple(
            WORLD_NODE + "/vehicles", _UNIT_CUBE_VERTICES, _UNIT_CUBE_FACES,
            batched_wxyzs=boxes.wxyzs, batched_positions=boxes.positions_m,
            batched_scales=boxes.scales_m, batched_colors=boxes.colors_rgb,
            lod="off", flat_shading=True, cast_shadow=False, receive_shadow=False,
        )  # fmt: skip

    def close(self) -> None:
        """Stop the viser server. Safe to call twice; later updates are ignored."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self._server.stop()
        logger.info("session view on port %d closed", self.port)
