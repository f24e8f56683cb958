"""The viser driving view: scene geometry (pure) and the SessionView server."""

from __future__ import annotations

import asyncio
import socket
import threading
import time
import urllib.request
from collections import Counter
from collections.abc import Sequence

import numpy as np
import pytest

from tgld.road import Road
from tgld.scenario import initial_world, load_scenario
from tgld.sim import World, with_vehicle
from tgld.vehicle import BLINKER_LEFT, ROLE_AV, ROLE_HV, ROLE_LV, ROLE_SV
from web_ui.view import (
    BLINK_HZ,
    HUD_SPEED_HZ,
    LAMP_LIT_RGB,
    LAMP_OFF_RGB,
    MAIN_ROLE,
    MIRROR_ROLES,
    PARTICIPANT_ROLES,
    ROLE_COLORS_RGB,
    ROLE_PATH_PREFIX,
    ROLE_SPECS,
    SPECTATOR_ROLE,
    VIEW_HOST,
    WORLD_NODE,
    SessionView,
    anchored_camera,
    blink_on,
    chase_camera,
    frame_due,
    hud_html,
    hv_anchor_m,
    in_view,
    indicator_instances,
    road_meshes,
    role_camera,
    role_of_path,
    vehicle_instances,
)
from web_ui.viser_client import viser_client_dir, viser_client_url


@pytest.fixture
def world() -> World:
    """The shipped scenario's start world."""
    return initial_world(load_scenario())


@pytest.fixture
def view(world: World):
    """A running SessionView on a free port, closed afterwards."""
    v = SessionView(world.params.road)
    yield v
    v.close()


def _with_time(world: World, t_s: float) -> World:
    return World(t_s, world.tick, world.vehicles, world.params, world.collisions)


# ---- pure geometry ----------------------------------------------------------


def test_vehicle_bodies_have_role_colours_and_real_size(world: World) -> None:
    inst = vehicle_instances(world.vehicles)
    n = len(world.vehicles)
    assert inst.positions_m.shape == (2 * n, 3)
    for i, v in enumerate(world.vehicles):
        assert tuple(inst.colors_rgb[i]) == ROLE_COLORS_RGB[v.role]
        assert inst.scales_m[i, 0] == pytest.approx(v.length_m)
        assert inst.scales_m[i, 1] == pytest.approx(v.width_m)
        assert inst.positions_m[i, :2] == pytest.approx((v.x_m, v.y_m))
        # Every cabin is a darker shade of its body and sits on top of it.
        assert (inst.colors_rgb[n + i] < inst.colors_rgb[i]).any()
        assert inst.positions_m[n + i, 2] > inst.positions_m[i, 2]
    assert {ROLE_SV, ROLE_HV, ROLE_AV, ROLE_LV} <= {v.role for v in world.vehicles}


def test_heading_turns_the_body_about_z(world: World) -> None:
    sv = world.vehicle("SV")._replace(heading_rad=0.2)
    inst = vehicle_instances((sv,))
    w, x, y, z = inst.wxyzs[0]
    assert (x, y) == (0.0, 0.0)
    assert 2.0 * np.arctan2(z, w) == pytest.approx(0.2, abs=1e-6)


def test_blink_runs_at_the_blink_rate() -> None:
    period_s = 1.0 / BLINK_HZ
    ts = np.arange(0.0, 10.0, 0.01)
    on = np.array([blink_on(t) for t in ts])
    switches_on = np.count_nonzero(on[1:] & ~on[:-1])
    assert switches_on == pytest.approx(10.0 / period_s, abs=1.0)
    assert on.mean() == pytest.approx(0.5, abs=0.02)


def test_only_the_left_lamps_of_a_left_blinker_light(world: World) -> None:
    sv = world.vehicle("SV")._replace(blinker=BLINKER_LEFT)
    hv = world.vehicle("HV1")
    t_on = 0.1
    assert blink_on(t_on)
    lamps = indicator_instances((sv, hv), t_on)
    colors = [tuple(c) for c in lamps.colors_rgb]
    # Order per vehicle: front-left, rear-left, front-right, rear-right.
    assert colors[:4] == [LAMP_LIT_RGB, LAMP_LIT_RGB, LAMP_OFF_RGB, LAMP_OFF_RGB]
    assert colors[4:] == [LAMP_OFF_RGB] * 4
    # Left lamps sit on the SV's left side (+y), at its front and rear.
    assert lamps.positions_m[0, 1] > sv.y_m and lamps.positions_m[2, 1] < sv.y_m
    assert lamps.positions_m[0, 0] > sv.x_m > lamps.positions_m[1, 0]
    t_off = 0.5 / BLINK_HZ + 0.05
    assert not blink_on(t_off)
    dark = indicator_instances((sv,), t_off)
    assert {tuple(c) for c in dark.colors_rgb} == {LAMP_OFF_RGB}


def test_road_has_markings_barrier_and_hard_end() -> None:
    road = Road(lane_width_m=3.5, n_mainline_lanes=2, length_m=800.0, merge_start_m=100.0, ramp_end_m=350.0)
    meshes = road_meshes(road)
    assert {"/road/asphalt", "/road/markings", "/road/barrier", "/road/hard_end"} <= set(meshes)
    barrier = meshes["/road/barrier"].vertices
    # The barrier ends where the merge area starts, on the ramp / lane 1 boundary.
    assert barrier[:, 0].max() == pytest.approx(road.merge_start_m)
    assert barrier[:, 1].min() < 0.5 * road.lane_width_m < barrier[:, 1].max()
    end = meshes["/road/hard_end"].vertices
    assert end[:, 0].min() == pytest.approx(road.ramp_end_m)
    # The hard end blocks the ramp lane (centre y = 0) but not lane 1.
    assert end[:, 1].min() < 0.0 < end[:, 1].max() < road.lane_width_m
    marks = meshes["/road/markings"]
    assert marks.faces.max() < len(marks.vertices)
    # The ramp / lane 1 boundary is broken along the merge area: paint and gaps alternate there.
    y_b = 0.5 * road.lane_width_m
    on_boundary = marks.vertices[np.abs(marks.vertices[:, 1] - y_b) < 0.1]
    in_merge = on_boundary[(on_boundary[:, 0] > road.merge_start_m) & (on_boundary[:, 0] < road.ramp_end_m)]
    assert len(in_merge) >= 8 * 5


def test_no_barrier_when_the_merge_area_starts_at_the_ramp_start() -> None:
    meshes = road_meshes(Road(ramp_start_m=0.0, merge_start_m=0.0, ramp_end_m=250.0))
    assert "/road/barrier" not in meshes


def test_chase_camera_is_behind_and_above_the_hv(world: World) -> None:
    hv = world.vehicle("HV1")
    position, look_at = chase_camera(hv)
    assert position[0] < hv.x_m < look_at[0]
    assert position[1] == pytest.approx(hv.y_m) and look_at[1] == pytest.approx(hv.y_m)
    assert position[2] > look_at[2] > 0.0


def test_hud_shows_speed_in_both_units_and_escapes_text(world: World) -> None:
    hv = world.vehicle("HV1")._replace(speed_mps=25.0)
    content = hud_html((hv,), {"trial": "Trial 2 of 4", "phase": "Drive", "message": "<b>Pull over</b>"})
    assert "90 km/h" in content and "25.0 m/s" in content
    assert "Trial 2 of 4" in content and "Drive" in content
    assert "&lt;b&gt;Pull over&lt;/b&gt;" in content and "<b>Pull" not in content


def test_hud_builds_trial_text_from_the_runtime_fields(world: World) -> None:
    hv = world.vehicle("HV1")
    content = hud_html((hv,), {"phase": "pull_over", "trial_index": 1, "n_trials": 4, "condition": "baseline"})
    assert "Trial 2 of 4" in content and "Pulling over" in content and "brakes to a stop" in content
    assert "baseline" not in content  # participants stay blind to the condition


# ---- the server ---------------------------------------------------------------


def test_view_listens_on_loopback_and_serves_the_client(view: SessionView) -> None:
    assert view.server.get_host() == "127.0.0.1"
    assert view.port > 0
    with urllib.request.urlopen(f"http://127.0.0.1:{view.port}/", timeout=5) as r:
        assert r.status == 200
        assert b"<html" in r.read(2000).lower()


def _camera_report(position: Sequence[float], look_at: Sequence[float]) -> bytes:
    """A browser's camera report (viser's ``ViewerCameraMessage``), as it goes on the wire."""
    import msgspec
    from viser._messages import ViewerCameraMessage

    camera = ViewerCameraMessage(
        wxyz=(1.0, 0.0, 0.0, 0.0), position=tuple(position), fov=1.0, near=0.1, far=1000.0,
        image_height=720, image_width=1280, look_at=tuple(look_at), up_direction=(0.0, 0.0, 1.0),
    )  # fmt: skip
    return msgspec.msgpack.encode(camera.as_serializable_dict())


def _messages_of_frame(frame: bytes) -> list[tuple[str, str | None]]:
    """(type, node name) of each viser message in one websocket frame (viser 1.1.1's wire format:
    two little-endian lengths, a zstd-compressed msgpack window, then binary buffers)."""
    import msgspec
    import zstandard

    n_inner = int.from_bytes(frame[:8], "little")
    n_compressed = int.from_bytes(frame[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(frame[16 : 16 + n_compressed], max_output_size=n_inner)
    return [(m["type"], m.get("name")) for m in msgspec.msgpack.decode(inner)["messages"]]


class ViewClients:
    """Headless viser clients of a view (one per role path), on an event loop thread of their own.

    Each sends the first camera report a browser sends, which is what makes viser count a client,
    and counts the messages it receives by type (``received[role]``) and by node name (``names[role]``).
    """

    def __init__(self, view: SessionView, roles: Sequence[str | None]) -> None:
        self.view = view
        self.roles = list(roles)
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, daemon=True)
        self._socks: list = []
        self._by_role: dict[str | None, object] = {}
        self.received: dict[str | None, Counter[str]] = {r: Counter() for r in self.roles}
        self.names: dict[str | None, Counter[str]] = {r: Counter() for r in self.roles}

    def report_camera(self, role: str | None, position: Sequence[float], look_at: Sequence[float]) -> None:
        """Send a camera report from the client of ``role``, as a browser does when its camera moves."""
        ws = self._by_role[role]
        asyncio.run_coroutine_threadsafe(ws.send(_camera_report(position, look_at)), self._loop).result(10.0)  # type: ignore[attr-defined]

    async def _connect(self, role: str | None):
        import viser
        import websockets
        from websockets.typing import Subprotocol

        path = ROLE_PATH_PREFIX + role if role is not None else "/"
        ws = await websockets.connect(
            f"ws://127.0.0.1:{self.view.port}{path}", subprotocols=[Subprotocol(f"viser-v{viser.__version__}")],
            max_size=None, max_queue=None,
        )  # fmt: skip
        self._by_role[role] = ws
        await ws.send(_camera_report((0.0, 0.0, 10.0), (0.0, 0.0, 0.0)))

        async def drain() -> None:
            try:
                async for frame in ws:
                    for kind, name in _messages_of_frame(frame):
                        self.received[role][kind] += 1
                        if name is not None:
                            self.names[role][name] += 1
            except websockets.ConnectionClosed:
                pass

        asyncio.ensure_future(drain())
        return ws

    def __enter__(self) -> dict[str | None, int]:
        """Connect every client; returns each role's client id once the view counts them all."""
        self._thread.start()
        for role in self.roles:
            self._socks.append(asyncio.run_coroutine_threadsafe(self._connect(role), self._loop).result(10.0))
        deadline = time.monotonic() + 10.0
        # viser lists a client before its connect callback (which reads the role) has run.
        while any(self.view.role_count(r) < self.roles.count(r) for r in set(self.roles)):
            assert time.monotonic() < deadline, "the clients did not connect"
            time.sleep(0.02)
        ids = {self.view.client_role(cid): cid for cid in self.view.server.get_clients()}
        assert set(ids) == set(self.roles), ids
        return ids

    def __exit__(self, *exc: object) -> None:
        for ws in self._socks:
            asyncio.run_coroutine_threadsafe(ws.close(), self._loop).result(10.0)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(10.0)


def test_update_draws_every_vehicle_in_its_role_colour(view: SessionView, world: World) -> None:
    world = with_vehicle(world, world.vehicle("SV")._replace(blinker=BLINKER_LEFT))
    with ViewClients(view, [MAIN_ROLE]) as ids:
        view.update(world, {"trial": "Trial 1", "phase": "Drive"})
        mesh = view.client_boxes(ids[MAIN_ROLE])
        assert mesh is not None
        n = len(world.vehicles)
        colors = np.asarray(mesh.batched_colors)
        assert [tuple(c) for c in colors[:n]] == [ROLE_COLORS_RGB[v.role] for v in world.vehicles]
        assert np.asarray(mesh.batched_positions)[:n, 0] == pytest.approx([v.x_m for v in world.vehicles])
        assert "Trial 1" in view.hud_content and "km/h" in view.hud_content

        # The next tick moves the same batched node rather than adding nodes.
        moved = World(world.t_s + 0.1, world.tick + 1,
                      tuple(v._replace(x_m=v.x_m + 1.0) for v in world.vehicles), world.params)  # fmt: skip
        view.update(moved, {})
        assert view.client_boxes(ids[MAIN_ROLE]) is mesh
        assert np.asarray(mesh.batched_positions)[:n, 0] == pytest.approx([v.x_m + 1.0 for v in world.vehicles])


def test_indicator_colours_follow_the_blink(view: SessionView, world: World) -> None:
    world = with_vehicle(world, world.vehicle("SV")._replace(blinker=BLINKER_LEFT))
    sv_i = world.index("SV")
    with ViewClients(view, [MAIN_ROLE]) as ids:
        view.update(_with_time(world, 0.1), {})
        boxes = view.client_boxes(ids[MAIN_ROLE])
        assert boxes is not None
        lamp = 2 * len(world.vehicles) + 4 * sv_i  # the SV's front-left lamp (rows as vehicle_boxes)
        assert tuple(boxes.batched_colors[lamp]) == LAMP_LIT_RGB
        view.update(_with_time(world, 0.5 / BLINK_HZ + 0.05), {})
        assert tuple(boxes.batched_colors[lamp]) == LAMP_OFF_RGB


def _moving(world: World, t_s: float) -> World:
    """``world`` with every car ``t_s`` seconds further on at its speed (time and tick set to match)."""
    vehicles = tuple(v._replace(x_m=v.x_m + v.speed_mps * t_s) for v in world.vehicles)
    return World(t_s, round(t_s * 60), vehicles, world.params, world.collisions)


def test_mirrors_are_drawn_at_the_mirror_rate_with_their_cars_and_camera_together(world: World) -> None:
    view = SessionView(world.params.road, mirror_hz=10.0)
    try:
        with ViewClients(view, [MAIN_ROLE, "rear"]) as ids:
            main, rear = ids[MAIN_ROLE], ids["rear"]
            hv_i = world.index("HV1")
            frames0 = view.client_frames
            drawn_at: dict[str, list[float]] = {MAIN_ROLE: [], "rear": []}
            for k in range(60):  # 1 s at the 60 Hz render rate
                w = _moving(world, k / 60)
                view.update(w, {})
                for role, cid in ((MAIN_ROLE, main), ("rear", rear)):
                    boxes = view.client_boxes(cid)
                    assert boxes is not None
                    x = float(np.asarray(boxes.batched_positions)[hv_i, 0])
                    if x == pytest.approx(w.vehicles[hv_i].x_m):
                        drawn_at[role].append(k / 60)
            assert drawn_at[MAIN_ROLE] == pytest.approx([k / 60 for k in range(60)]), "the main view: every update"
            assert drawn_at["rear"] == pytest.approx([k / 10 for k in range(10)]), "the mirror: at 10 Hz"
            assert view.client_frames - frames0 == 60 + 10
            # The mirror's world moved with its cars: its camera, in road coordinates, stands where the HV
            # stood at its last drawing.
            rear_cam = view.server.get_clients()[rear].camera
            hv_then = _moving(world, 0.9).vehicle("HV1")
            anchor = view.client_anchor_m(rear)
            assert anchor is not None and np.allclose(anchor, hv_anchor_m(hv_then))
            assert np.allclose(rear_cam.position + anchor, role_camera("rear", hv_then).position_m)
            assert np.allclose(rear_cam.look_at + anchor, role_camera("rear", hv_then).look_at_m)
    finally:
        view.close()


def test_each_roles_camera_is_its_anchored_camera_plus_the_anchor(world: World) -> None:
    hv0 = world.vehicle("HV1")
    for x_m, y_m in ((0.0, 0.0), (123.4, 3.5), (987.6, -3.5)):
        hv = hv0._replace(x_m=x_m, y_m=y_m)
        for role in (*PARTICIPANT_ROLES, SPECTATOR_ROLE):
            world_pose, anchored = role_camera(role, hv), anchored_camera(role, hv)
            assert np.allclose(anchored.position_m + hv_anchor_m(hv), world_pose.position_m)
            assert np.allclose(anchored.look_at_m + hv_anchor_m(hv), world_pose.look_at_m)
            assert anchored.fov_v_rad == world_pose.fov_v_rad
            # The same pose wherever the HV is: it is sent once.
            assert np.array_equal(anchored.position_m, anchored_camera(role, hv0).position_m)


def _wait_for(cond, what: str) -> None:
    deadline = time.monotonic() + 10.0
    while not cond():
        assert time.monotonic() < deadline, what
        time.sleep(0.01)


def test_a_drive_sends_each_client_its_camera_once_and_moves_its_world(world: World) -> None:
    view = SessionView(world.params.road, mirror_hz=None)
    try:
        clients = ViewClients(view, [MAIN_ROLE, "rear"])
        with clients as ids:
            for k in range(30):
                w = _moving(world, k / 60)
                before = {r: clients.names[r][WORLD_NODE] for r in (MAIN_ROLE, "rear")}
                view.update(w, {})
                # Wait until the frame reached both clients, so no later frame replaces it in viser's buffer.
                _wait_for(
                    lambda b=before: all(clients.names[r][WORLD_NODE] > n for r, n in b.items()),
                    f"frame {k} did not arrive",
                )
            hv = w.vehicle("HV1")
            for role in (MAIN_ROLE, "rear"):
                cid = ids[role]
                root = view.client_anchor_m(cid)
                assert root is not None and np.allclose(root, hv_anchor_m(hv))
                camera = view.server.get_clients()[cid].camera
                assert np.allclose(camera.position + root, role_camera(role, hv).position_m)
                assert np.allclose(camera.look_at + root, role_camera(role, hv).look_at_m)
                # The road and the cars are the root's children: they move with it.
                names = clients.names[role]
                assert names[WORLD_NODE + "/road/asphalt"] >= 1 and "/road/asphalt" not in names
                assert names[WORLD_NODE] >= 30, "the root moved at every frame"
                # viser's initial camera, then the role's own, once: not one per frame.
                assert clients.received[role]["SetCameraPositionMessage"] <= 2
                assert clients.received[role]["SetCameraLookAtMessage"] <= 2
            assert view.camera_sends == 2

            # A browser whose camera was moved (a drag in the main view) gets its camera again, as when
            # every frame set it.
            main_cam = view.server.get_clients()[ids[MAIN_ROLE]].camera
            clients.report_camera(MAIN_ROLE, main_cam.position + np.array([0.0, 2.0, 1.0]), main_cam.look_at)

            def resent() -> bool:
                view.update(w, {})
                return view.camera_sends == 3

            _wait_for(resent, "the moved camera was not sent again")
            pose = anchored_camera(MAIN_ROLE, hv)
            _wait_for(lambda: np.allclose(main_cam.position, pose.position_m), "the camera did not go back")
    finally:
        view.close()


def test_the_huds_speed_is_refreshed_at_the_hud_rate_and_any_other_change_at_once(
    view: SessionView, world: World
) -> None:
    def at(t_s: float, speed_mps: float) -> World:
        hv = world.vehicle("HV1")._replace(speed_mps=speed_mps)
        return _with_time(with_vehicle(world, hv), t_s)

    with ViewClients(view, [MAIN_ROLE]) as ids:
        main = ids[MAIN_ROLE]
        view.update(at(1.0, 20.0), {"phase": "driving"})
        assert "72 km/h" in (view.client_hud(main) or "")
        view.update(at(1.0 + 1 / 60, 25.0), {"phase": "driving"})
        assert "90 km/h" in view.hud_content and "72 km/h" in (view.client_hud(main) or ""), "the speed waits"
        view.update(at(1.0 + 2 / 60, 25.0), {"phase": "pull_over"})
        hud = view.client_hud(main) or ""
        assert "Pulling over" in hud and "90 km/h" in hud, "a phase change goes at once, with the speed as it is"
        view.update(at(1.0 + 3 / 60, 26.0), {"phase": "pull_over"})
        assert "90 km/h" in (view.client_hud(main) or "")
        view.update(at(1.0 + 2 / 60 + 1 / HUD_SPEED_HZ, 26.0), {"phase": "pull_over"})
        assert "94 km/h" in (view.client_hud(main) or ""), "the speed again after 1 / HUD_SPEED_HZ"
    assert hud_html((), {}).startswith("<div") and hud_html((), {}).endswith("</div></div>")


def test_a_client_that_connects_between_updates_sees_the_world_at_once(view: SessionView, world: World) -> None:
    view.update(_moving(world, 0.5), {})  # then no update: a paused drive
    with ViewClients(view, ["left"]) as ids:
        boxes = view.client_boxes(ids["left"])
        assert boxes is not None
        hv_i = world.index("HV1")
        assert np.asarray(boxes.batched_positions)[hv_i, 0] == pytest.approx(_moving(world, 0.5).vehicles[hv_i].x_m)


def test_frame_due_reads_world_time() -> None:
    assert frame_due(None, 3.0, 10.0) and frame_due(2.9, 3.0, None)
    assert not frame_due(2.91, 2.99, 10.0) and frame_due(2.9, 3.0, 10.0) and frame_due(2.95, 3.0, 10.0)
    assert frame_due(5.0, 1.0, 10.0), "a replay that seeks back is drawn at once"
    # A phase shifts the slots: half a slot later, 3.0 s is inside one and 3.05 s starts the next.
    assert not frame_due(2.95, 3.0, 10.0, phase=0.5) and frame_due(2.96, 3.06, 10.0, phase=0.5)


def test_the_three_mirrors_are_drawn_at_different_updates(world: World) -> None:
    view = SessionView(world.params.road, mirror_hz=10.0)
    try:
        with ViewClients(view, [MAIN_ROLE, *MIRROR_ROLES]) as ids:
            hv_i = world.index("HV1")
            drawn: dict[str, list[int]] = {r: [] for r in MIRROR_ROLES}
            view.update(world, {})  # every client's first drawing comes at once
            for k in range(1, 61):  # then 1 s at the 60 Hz render rate
                w = _moving(world, k / 60)
                view.update(w, {})
                for role in MIRROR_ROLES:
                    boxes = view.client_boxes(ids[role])
                    assert boxes is not None
                    if float(np.asarray(boxes.batched_positions)[hv_i, 0]) == pytest.approx(w.vehicles[hv_i].x_m):
                        drawn[role].append(k)
            assert all(len(ks) == 10 for ks in drawn.values()), drawn  # each still at 10 Hz
            assert all(b - a == 6 for ks in drawn.values() for a, b in zip(ks, ks[1:], strict=False)), drawn
            at = [k for ks in drawn.values() for k in ks]
            assert len(at) == len(set(at)), f"two mirrors drawn at one update: {drawn}"
    finally:
        view.close()


def test_a_mirror_rate_must_be_a_positive_number(world: World) -> None:
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="mirror_hz"):
            SessionView(world.params.road, mirror_hz=bad)


def test_busy_port_moves_and_port_reports_the_real_one(world: World) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        busy = s.getsockname()[1]
        v = SessionView(world.params.road, port=busy)
        try:
            assert v.port != busy
            with urllib.request.urlopen(f"http://127.0.0.1:{v.port}/", timeout=5) as r:
                assert r.status == 200
        finally:
            v.close()


def test_close_stops_the_server_and_later_updates_are_ignored(world: World) -> None:
    v = SessionView(world.params.road)
    port = v.port
    v.update(world, {})
    v.close()
    v.close()  # idempotent
    with pytest.raises(OSError):
        socket.create_connection(("127.0.0.1", port), timeout=2).close()
    v.update(world, {})  # no error after close


def test_updates_from_another_thread_while_closing(world: World) -> None:
    v = SessionView(world.params.road)
    errors: list[BaseException] = []
    started = threading.Event()

    def loop() -> None:
        try:
            for i in range(300):
                v.update(_with_time(world, i / 60.0), {"phase": "Drive"})
                started.set()
        except BaseException as err:  # the test reports it below
            errors.append(err)

    t = threading.Thread(target=loop)
    t.start()
    started.wait(5.0)
    v.close()
    t.join(10.0)
    assert not t.is_alive()
    assert errors == []


def test_viser_client_dir_has_the_offline_client() -> None:
    d = viser_client_dir()
    text = (d / "index.html").read_text(encoding="utf-8", errors="replace")[:5000].lower()
    assert "<html" in text
    assert (
        viser_client_url("ws://h:8000/view/tok/main/ws")
        == "/viser-client/?websocket=ws%3A%2F%2Fh%3A8000%2Fview%2Ftok%2Fmain%2Fws"
    )


# ---- roles, mirrors and the proxy's side (issues 14.1, 15.2) ----------------------------


def _sv_point(world: World, dx_m: float, dy_m: float) -> np.ndarray:
    hv = world.vehicle("HV1")
    return np.array([hv.x_m + dx_m, hv.y_m + dy_m, 0.75])


def _views_seeing(world: World, dx_m: float, dy_m: float) -> list[str]:
    hv = world.vehicle("HV1")
    p = _sv_point(world, dx_m, dy_m)
    return [r for r in PARTICIPANT_ROLES if in_view(role_camera(r, hv), ROLE_SPECS[r].aspect, p)]


def test_each_mirror_looks_back_on_its_side(world: World) -> None:
    lane_m = world.params.road.lane_width_m
    assert _views_seeing(world, 30.0, 0.0) == [MAIN_ROLE], "a car ahead: only the main view"
    assert "rear" in _views_seeing(world, -25.0, 0.0), "a car behind in the lane: the rear-view mirror"
    right = _views_seeing(world, -12.0, -lane_m)
    assert "right" in right and "left" not in right, "behind on the ramp (to the right): the right mirror"
    left = _views_seeing(world, -12.0, lane_m)
    assert "left" in left and "right" not in left


def test_in_view_is_a_pinhole_frustum() -> None:
    from web_ui.view import CameraPose

    pose = CameraPose(np.zeros(3), np.array([10.0, 0.0, 0.0]), fov_rad := np.radians(60.0))
    half = np.tan(fov_rad / 2)
    assert in_view(pose, 1.0, np.array([10.0, 0.0, 0.0]))
    assert not in_view(pose, 1.0, np.array([-10.0, 0.0, 0.0])), "behind the camera"
    assert in_view(pose, 1.0, np.array([10.0, 0.99 * 10 * half, 0.0]))
    assert not in_view(pose, 1.0, np.array([10.0, 1.01 * 10 * half, 0.0]))
    assert in_view(pose, 2.0, np.array([10.0, 1.5 * 10 * half, 0.0])), "a wider image sees further aside"
    assert not in_view(pose, 2.0, np.array([10.0, 0.0, 1.01 * 10 * half])), "the vertical half-angle"


def test_role_of_path_reads_only_the_proxys_paths() -> None:
    assert role_of_path(ROLE_PATH_PREFIX + "main") == MAIN_ROLE
    assert role_of_path(ROLE_PATH_PREFIX + "rear?x=1") == "rear"
    assert role_of_path(ROLE_PATH_PREFIX + SPECTATOR_ROLE) == SPECTATOR_ROLE
    assert role_of_path("/") is None and role_of_path(ROLE_PATH_PREFIX + "boss") is None


def test_the_proxy_names_the_views_roles_and_path() -> None:
    from server.api import view_proxy

    assert view_proxy.PARTICIPANT_ROLES == PARTICIPANT_ROLES
    assert view_proxy.MAIN_ROLE == MAIN_ROLE and view_proxy.SPECTATOR_ROLE == SPECTATOR_ROLE
    assert view_proxy.ROLE_PATH_PREFIX == ROLE_PATH_PREFIX and view_proxy.VIEW_HOST == VIEW_HOST


def test_a_view_refuses_to_bind_beyond_loopback(world: World) -> None:
    with pytest.raises(ValueError, match="loopback"):
        SessionView(world.params.road, host="0.0.0.0")


def test_clients_get_their_roles_camera_and_only_main_counts(view: SessionView, world: World) -> None:
    import asyncio

    import msgspec
    import viser
    import websockets
    from viser._messages import ViewerCameraMessage
    from websockets.typing import Subprotocol

    view.update(world, {"phase": "driving"})
    camera = ViewerCameraMessage(
        wxyz=(1.0, 0.0, 0.0, 0.0), position=(0.0, 0.0, 10.0), fov=1.0, near=0.1, far=1000.0,
        image_height=720, image_width=1280, look_at=(0.0, 0.0, 0.0), up_direction=(0.0, 0.0, 1.0),
    )  # fmt: skip
    first = msgspec.msgpack.encode(camera.as_serializable_dict())

    async def connect(path: str):
        ws = await websockets.connect(
            f"ws://127.0.0.1:{view.port}{path}", subprotocols=[Subprotocol(f"viser-v{viser.__version__}")],
            max_size=None,
        )  # fmt: skip
        await ws.send(first)
        return ws

    async def scenario() -> None:
        socks = [await connect(p) for p in ("/", ROLE_PATH_PREFIX + "rear", ROLE_PATH_PREFIX + SPECTATOR_ROLE)]
        deadline = asyncio.get_running_loop().time() + 10.0
        # viser lists a client before its connect callback (which records the role) has run on viser's
        # thread pool: wait until all three are registered with their roles, not only connected.
        roles = (None, "rear", SPECTATOR_ROLE)
        while view.client_count() < 3 or sum(view.role_count(r) for r in roles) < 3:
            assert asyncio.get_running_loop().time() < deadline, "clients did not connect"
            await asyncio.sleep(0.05)
        assert view.main_client_count() == 0, "no role, a mirror and a spectator are not the main view"
        assert view.role_count(None) == 1 and view.role_count("rear") == 1
        main = await connect(ROLE_PATH_PREFIX + MAIN_ROLE)
        while view.main_client_count() < 1:
            assert asyncio.get_running_loop().time() < deadline, "the main client did not connect"
            await asyncio.sleep(0.05)
        assert view.main_connects == 1
        view.update(world, {"phase": "driving"})
        clients = view.server.get_clients()
        hv = world.vehicle("HV1")
        rear = next(c for cid, c in clients.items() if view.client_role(cid) == "rear")
        rear_id = next(cid for cid in clients if view.client_role(cid) == "rear")
        anchor = view.client_anchor_m(rear_id)
        assert anchor is not None
        assert np.allclose(rear.camera.position + anchor, role_camera("rear", hv).position_m)
        assert rear.camera.fov == pytest.approx(np.radians(ROLE_SPECS["rear"].fov_v_deg))
        await main.close()
        while view.main_client_count() > 0:
            assert asyncio.get_running_loop().time() < deadline, "the main client did not leave"
            await asyncio.sleep(0.05)
        for s in socks:
            await s.close()

    asyncio.run(scenario())
