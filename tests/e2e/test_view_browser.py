"""The viser driving view in a real browser, without the app: camera, scene and HUD."""

from __future__ import annotations

import time

import numpy as np
import pytest

from tgld.scenario import initial_world, load_scenario
from tgld.sim import World, with_vehicle
from tgld.vehicle import BLINKER_LEFT
from web_ui.view import MAIN_ROLE, ROLE_PATH_PREFIX, SessionView, chase_camera

pytestmark = pytest.mark.e2e

CONNECT_TIMEOUT_S = 30.0


def _wait_for(predicate, timeout_s: float, what: str) -> None:
    """Poll ``predicate`` until it holds; fail after ``timeout_s`` with ``what``."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.05)


def test_browser_gets_the_chase_camera_and_sees_the_vehicles(page, artifacts_dir, screen_stats) -> None:
    scenario = load_scenario()
    world = initial_world(scenario)
    world = with_vehicle(world, world.vehicle("SV")._replace(blinker=BLINKER_LEFT))
    view = SessionView(scenario.road)
    try:
        view.update(world, {"trial_index": 0, "n_trials": 4, "phase": "driving"})
        # As the app's proxy does (server.api.view_proxy), the client names its role in the path.
        upstream = f"ws://127.0.0.1:{view.port}{ROLE_PATH_PREFIX}{MAIN_ROLE}"
        page.goto(f"http://127.0.0.1:{view.port}/?websocket={upstream}")
        _wait_for(lambda: view.main_client_count() == 1, CONNECT_TIMEOUT_S, "the browser to connect to viser")
        # Drive the view for a while as the runtime would, so the client gets per-client camera updates.
        for i in range(30):
            view.update(World(0.1 + i / 60.0, i, world.vehicles, world.params), {"phase": "driving"})
        cid, client = next(iter(view.server.get_clients().items()))
        # The client's world hangs at minus the HV's position (web_ui.view.WORLD_NODE): its camera, in road
        # coordinates, is the reported one plus that anchor.
        want_pos, want_look = chase_camera(world.vehicle("HV1"))
        anchor = view.client_anchor_m(cid)
        assert anchor is not None
        _wait_for(
            lambda: (
                np.allclose(client.camera.position + anchor, want_pos, atol=0.05)
                and np.allclose(client.camera.look_at + anchor, want_look, atol=0.05)
            ),
            10.0,
            "the client to report the chase camera",
        )
        # The browser's own camera reports echo the camera it was sent: they do not make the view send it again.
        for i in range(30, 60):
            view.update(World(0.1 + i / 60.0, i, world.vehicles, world.params), {"phase": "driving"})
            page.wait_for_timeout(20)
        assert view.camera_sends == 1, view.camera_sends
        page.get_by_text("km/h").first.wait_for(timeout=10_000)
        # Give the software renderer a few frames after the last update.
        page.wait_for_timeout(1500)
        png = page.screenshot(path=str(artifacts_dir / "view_only.png"))
    finally:
        view.close()
    stats = screen_stats(png)
    assert stats["std"] > 20.0, stats
    assert stats["asphalt"] > 0.05, stats
    assert stats["hv_blue"] > 0.001, stats  # the HV right ahead of the camera
    assert stats["sv_orange"] > 0.001, stats  # the SV on the ramp beside it
    assert stats["lv_green"] > 0.0001, stats  # the leader further ahead
