"""The participant's views in Chromium: the SV stays in sight (mirrors, issue 14.1) and a reload resumes like a
start (issue 14.3). Both read the stored ticks back from the database."""

from __future__ import annotations

import io
import json
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from sqlalchemy import create_engine, text

from tests.e2e.conftest import serve, write_protocol, write_scenario
from tgld.scenario import initial_world, load_scenario
from web_ui.view import MAIN_ROLE, MIRROR_HZ, MIRROR_ROLES, PARTICIPANT_ROLES, ROLE_SPECS, in_view, role_camera

pytestmark = pytest.mark.e2e

PAGE_READY_TIMEOUT_MS = 60_000
DRIVE_TIMEOUT_S = 20.0
"""Trial timeout of the mirror test's scenario [s]: long enough for the SV's whole interaction window."""
LV_X_M = 100.0
"""The mirror test's start of the leading AV2 [m] (the shipped scenario: 60 m); see ``_mirror_drive``."""
SIGHT_RANGE_M = 80.0
"""The SV must be in some view whenever it is this close (issue 14.1) [m]."""
SHOT_EVERY_S = 1.0
SV_BODY_Z_M = 0.75
"""Height of the SV's body centre above the road [m] (web_ui.view: clearance + half the body)."""
MIN_SV_PIXELS = 3
"""Orange pixels that show the SV in a screenshot of one view."""
VIEW_IDS = {"main": "view", "rear": "view-rear", "left": "view-left", "right": "view-right"}

# Only the 3D pictures count: the page's overlays and viser's HUD panel (whose "Orange car signals"
# line is orange text) are hidden while the test takes its screenshots.
HIDE_OVERLAYS = ".topbar, .message, .help { visibility: hidden !important; }"
HIDE_PANELS = "body * { visibility: hidden !important; } canvas { visibility: visible !important; }"


def _pixels_by_view(png: bytes, boxes: dict[str, Any]) -> dict[str, int]:
    """Pixels of the SV's orange (the rule of tests/e2e/conftest.py's screen statistics) in each view.

    ``boxes`` are the mirrors' page boxes; the main view is the rest of the page.
    """
    from PIL import Image

    rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(np.int32)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    orange = (r - b > 120) & (g < r) & (g > b)
    out: dict[str, int] = {}
    rest = orange.copy()
    for role, box in boxes.items():
        x0, y0 = int(box["x"]), int(box["y"])
        x1, y1 = int(box["x"] + box["width"]) + 1, int(box["y"] + box["height"]) + 1
        out[role] = int(np.count_nonzero(orange[y0:y1, x0:x1]))
        rest[y0:y1, x0:x1] = False
    out["main"] = int(np.count_nonzero(rest))
    return out


def _state(page) -> dict:
    return page.evaluate("() => window.tgldParticipant && window.tgldParticipant.state") or {}


def _wait_driving(page) -> None:
    page.wait_for_function(
        "() => { const d = window.tgldParticipant; return d && d.wsOpen && d.iframeHooked"
        " && d.state && d.state.phase === 'driving'; }",
        timeout=PAGE_READY_TIMEOUT_MS,
    )
    page.frame_locator("#view").get_by_text("km/h").first.wait_for(timeout=PAGE_READY_TIMEOUT_MS)


def _hide_overlays(page) -> None:
    """From the first moment of every frame: the page's overlays and the main view's HUD panel hidden."""
    css = json.dumps({"top": HIDE_OVERLAYS, "main": HIDE_PANELS})
    page.add_init_script(
        "(() => { const css = " + css + ";"
        " const main = decodeURIComponent(location.search).includes('/main/ws');"
        " const text = window.top === window ? css.top : (main ? css.main : '');"
        " if (!text) return;"
        " const add = () => { const s = document.createElement('style'); s.textContent = text;"
        " document.head.appendChild(s); };"
        " if (document.head) add(); else document.addEventListener('DOMContentLoaded', add); })();"
    )


def _rows(conn, sql: str, **params) -> list[Any]:
    rows = conn.execute(text(sql), params).all()
    conn.rollback()
    return rows


SMALL_VIEWPORT = {"width": 800, "height": 450}
"""16:9 as the main view's geometry assumes, and small: software WebGL draws four canvases on this machine."""


@pytest.mark.slow
def test_the_sv_is_in_a_view_throughout_the_interaction_window_with_the_throttle_held(
    tmp_path: Path, browser, artifacts_dir, answer_first_pages
) -> None:
    context = browser.new_context(viewport=SMALL_VIEWPORT)
    try:
        _mirror_drive(tmp_path, context.new_page(), artifacts_dir, answer_first_pages)
    finally:
        context.close()


def _mirror_drive(tmp_path: Path, page, artifacts_dir: Path, answer_first_pages) -> None:
    # AV2 starts 40 m further ahead. With the throttle held from the start, the HV closes on AV2, and in the
    # shipped start (AV2 23 m ahead of HV1, every start jittered by +-6 m and +-1.5 m/s) it ran into AV2
    # before the SV signalled in 34 of 40 headless starts at full throttle (CI, 2026-12-25: a collision at 4.2 s,
    # no blinker). With AV2 at 100 m: 0 of 40; blinker 3.7-4.5 s, collision 5.4-6.8 s at the earliest.
    scenario_path = write_scenario(tmp_path / "scenario.toml", timeout_s=DRIVE_TIMEOUT_S, lv_x_m=LV_X_M)
    # The deadman at its largest (5 s): this test's own bounding boxes and screenshots block the page's main thread,
    # and with it the 10 Hz input heartbeat, for about a second (CI, 2026-12-25: boxes 1.0 s, then a deadman release
    # at 1.2 s, the held throttle let go, a collision at 6 s before the SV signalled). The deadman has its own tests
    # (tests/server); here the throttle must stay held while the views are checked.
    gen = serve(
        tmp_path,
        protocol_path=write_protocol(tmp_path / "protocol.yaml"),
        scenario_path=scenario_path,
        deadman_timeout_s=5.0,
    )
    server = next(gen)
    shots_dir = tmp_path / "mirror-shots"
    shots_dir.mkdir()
    try:
        created = server.create_session("MIRROR1")
        answer_first_pages(server, created["token"])
        _hide_overlays(page)
        page.goto(server.base_url + created["link"])
        page.wait_for_function(
            "() => { const s = window.tgldParticipant && window.tgldParticipant.state; return s && s.phase === 'driving'; }",
            timeout=PAGE_READY_TIMEOUT_MS,
        )
        # Hold the throttle for the whole drive, from its first moment (the page has the focus).
        page.keyboard.down("ArrowUp")
        t_start = time.monotonic()
        trial_id = _state(page)["trial_id"]
        assert page.evaluate("() => window.tgldParticipant.mirrorsLoaded") == 3, "the drive starts with the mirrors"

        # A screenshot of every view about once a second.
        t_prep = time.monotonic()
        boxes = {role: page.locator(f"#{el}").bounding_box() for role, el in VIEW_IDS.items() if role != "main"}
        print(
            f"mirror test: ready to shoot {t_prep - t_start:.1f} s after the start, boxes {time.monotonic() - t_prep:.1f} s"
        )
        shots: list[dict[str, Any]] = []
        deadline = time.monotonic() + DRIVE_TIMEOUT_S + 30.0
        while time.monotonic() < deadline:
            st = _state(page)
            if st.get("phase") != "driving":
                break
            # One capture of the whole page (the main view fills it, the mirrors sit on top), split by the
            # mirrors' boxes: a capture waits for a frame of every canvas, which software WebGL makes slow.
            t_shot = time.monotonic()
            png = page.screenshot(path=str(shots_dir / f"{len(shots):03d}.png"))
            shots.append({"t_s": st.get("t_s"), "pixels": _pixels_by_view(png, boxes),
                          "capture_s": time.monotonic() - t_shot})  # fmt: skip
            page.wait_for_timeout(int(SHOT_EVERY_S * 1000))
        page.keyboard.up("ArrowUp")
        print(f"mirror test: {len(shots)} screenshots in {time.monotonic() - t_start:.1f} s of driving")
        assert shots, "no screenshot during the drive"
    finally:
        try:
            next(gen)
        except StopIteration:
            pass

    # The stored positions: HV and SV per tick, and the interaction window (SV's blinker to the end).
    engine = create_engine(server.database_url)
    try:
        with engine.connect() as conn:
            events = {
                r.kind: r.t_s
                for r in _rows(conn, "SELECT kind, t_s FROM events WHERE trial_id = :t ORDER BY id", t=trial_id)
            }
            samples = _rows(
                conn,
                "SELECT tick, t_s, vid, role, x_m, y_m FROM samples WHERE trial_id = :t AND role IN ('hv', 'sv')"
                " ORDER BY tick",
                t=trial_id,
            )
    finally:
        engine.dispose()
    assert "blinker_on" in events, f"the SV never signalled: {events}"
    t0 = events["blinker_on"]
    by_tick: dict[int, dict[str, Any]] = {}
    for r in samples:
        by_tick.setdefault(r.tick, {"t_s": r.t_s})[r.role] = (r.x_m, r.y_m)
    hv0 = initial_world(load_scenario(scenario_path)).vehicle("HV1")

    def seeing(rec: dict[str, Any]) -> list[str]:
        hv = hv0._replace(x_m=rec["hv"][0], y_m=rec["hv"][1])
        p = np.array([rec["sv"][0], rec["sv"][1], SV_BODY_Z_M])
        return [r for r in PARTICIPANT_ROLES if in_view(role_camera(r, hv), ROLE_SPECS[r].aspect, p)]

    both = [rec for _, rec in sorted(by_tick.items()) if "hv" in rec and "sv" in rec]
    seen = [set(seeing(rec)) for rec in both]
    t_both = np.array([rec["t_s"] for rec in both])

    def shown(i: int) -> bool:
        """The SV is in the main view at tick i, or in a mirror's picture: a mirror is drawn at MIRROR_HZ, so
        at tick i it shows the world of some tick of the last mirror period, and it shows the SV whatever
        tick that was only when the SV was in its frustum at each of them."""
        if MAIN_ROLE in seen[i]:
            return True
        recent = range(int(np.searchsorted(t_both, t_both[i] - 1.0 / MIRROR_HZ)), i + 1)
        return any(all(role in seen[k] for k in recent) for role in MIRROR_ROLES)

    window = [i for i, rec in enumerate(both) if rec["t_s"] >= t0]
    assert window, "no stored tick in the interaction window"
    near = [
        i for i in window if np.hypot(both[i]["sv"][0] - both[i]["hv"][0], both[i]["sv"][1] - both[i]["hv"][1]) <= 80.0
    ]
    unseen = [(both[i]["t_s"], both[i]["sv"], both[i]["hv"]) for i in near if not shown(i)]
    summary = {
        "window_ticks": len(window),
        "near_ticks": len(near),
        "unseen_ticks": len(unseen),
        "shots": shots,
        "blinker_on_t_s": t0,
        "events": events,
    }
    (shots_dir / "summary.json").write_text(json.dumps(summary, indent=1, default=str))
    kept = artifacts_dir / "mirror-shots"
    shutil.rmtree(kept, ignore_errors=True)
    shutil.copytree(shots_dir, kept)
    print(f"mirror test: screenshots in {shots_dir} (copied to {kept}); {len(near)} ticks within 80 m")
    assert near, "the SV was never within 80 m in the interaction window"
    assert not unseen, f"{len(unseen)} of {len(near)} ticks with the SV in no view, first {unseen[:3]}"

    # The screenshots agree: in the window and within range, the SV's orange is in some view.
    t_samples = np.array(sorted(by_tick))
    for shot in shots:
        if shot["t_s"] is None or shot["t_s"] < t0:
            continue
        tick = int(t_samples[np.argmin(np.abs(np.array([by_tick[k]["t_s"] for k in t_samples]) - shot["t_s"]))])
        rec = by_tick[tick]
        if "sv" not in rec or np.hypot(rec["sv"][0] - rec["hv"][0], rec["sv"][1] - rec["hv"][1]) > SIGHT_RANGE_M:
            continue
        assert max(shot["pixels"].values()) >= MIN_SV_PIXELS, f"the SV shows in no view at t={shot['t_s']}: {shot}"


def test_a_reload_mid_drive_keeps_the_world_frozen_until_the_new_view_connects(
    long_drive_server, page, artifacts_dir, answer_first_pages
) -> None:
    live_server = long_drive_server  # the default practice could end before the reload on a loaded machine
    created = live_server.create_session("RELOAD1")
    answer_first_pages(live_server, created["token"])
    page.goto(live_server.base_url + created["link"])
    _wait_driving(page)
    trial_id = _state(page)["trial_id"]
    page.locator("#view").click(position={"x": 640, "y": 500})
    page.keyboard.down("ArrowUp")
    page.wait_for_timeout(1500)
    page.keyboard.up("ArrowUp")

    # The frame rate of the main view with the mirrors on and off (reported, not a target).
    fps_js = """async () => { const w = document.getElementById('view').contentWindow; let n = 0;
        const t0 = performance.now(); await new Promise(res => { const f = () => { n += 1;
        if (performance.now() - t0 < 2000) w.requestAnimationFrame(f); else res(); }; w.requestAnimationFrame(f); });
        return n / ((performance.now() - t0) / 1000); }"""
    fps_mirrors = page.evaluate(fps_js)
    page.evaluate("() => { document.getElementById('mirrors').style.display = 'none'; }")
    fps_alone = page.evaluate(fps_js)
    page.evaluate("() => { document.getElementById('mirrors').style.display = ''; }")

    created_ms: dict[str, float] = {}

    def on_ws(ws) -> None:
        kind = "main_view" if "/main/ws" in ws.url else ("page" if "/ws/p/" in ws.url else None)
        if kind is not None and kind not in created_ms:
            created_ms[kind] = time.time() * 1e3

    t_reload_ms = time.time() * 1e3
    page.on("websocket", on_ws)
    page.reload()
    _wait_driving(page)
    assert _state(page)["trial_id"] == trial_id, "the same trial resumed"
    page.wait_for_timeout(1000)

    engine = create_engine(live_server.database_url)
    try:
        with engine.connect() as conn:
            ev = _rows(
                conn,
                "SELECT kind, tick, unix_ms, detail FROM events WHERE trial_id = :t AND kind IN ('pause', 'resume')"
                " ORDER BY id",
                t=trial_id,
            )
            ticks = [r.tick for r in _rows(conn, "SELECT tick FROM samples WHERE trial_id = :t AND role = 'hv'"
                                           " ORDER BY id", t=trial_id)]  # fmt: skip
    finally:
        engine.dispose()
    assert [e.kind for e in ev] == ["pause", "resume"], ev
    pause, resume = ev
    figures = {
        "pause_after_reload_ms": pause.unix_ms - t_reload_ms,
        "frozen_ms": resume.unix_ms - pause.unix_ms,
        "resume_after_main_view_created_ms": resume.unix_ms - created_ms.get("main_view", float("nan")),
        "fps_main_with_mirrors": fps_mirrors,
        "fps_main_alone": fps_alone,
    }
    (artifacts_dir / "reload_figures.json").write_text(json.dumps(figures, indent=1))
    print("reload figures:", figures)
    assert pause.tick == resume.tick, "no tick between the pause and the resume: the world was frozen"
    assert ticks == list(range(ticks[0], ticks[0] + len(ticks))), "one sample per tick, none lost or repeated"
    assert pause.unix_ms >= t_reload_ms - 1.0
    assert "page" in created_ms and "main_view" in created_ms, created_ms
    # pagehide: the old world stopped before the new page had even opened its websocket...
    assert pause.unix_ms < created_ms["page"], (pause.unix_ms, created_ms)
    # ... and it ran again only after the new page's main view had connected.
    assert resume.unix_ms > created_ms["main_view"], (resume.unix_ms, created_ms)
    assert "main view clients=1" in resume.detail


def test_an_admin_watches_through_the_spectator_proxy_and_an_outsider_cannot(
    live_server, browser, answer_first_pages
) -> None:
    import asyncio
    import threading
    import urllib.parse

    import websockets

    from tests.e2e.conftest import admin_context

    created = live_server.create_session("WATCH1")
    token = created["token"]
    answer_first_pages(live_server, token)
    ws_base = live_server.base_url.replace("http", "ws", 1)

    # A headless participant page holds the session live (its view open; the drive waits for its ready).
    stop, opened = threading.Event(), threading.Event()

    def hold() -> None:
        async def run() -> None:
            async with websockets.connect(f"{ws_base}/ws/p/{token}") as ws:
                while not stop.is_set():
                    try:
                        msg = json.loads(await asyncio.wait_for(ws.recv(), 0.2))
                    except TimeoutError:
                        continue
                    if msg.get("type") == "state" and msg.get("viser_port") is not None:
                        opened.set()

        asyncio.run(run())

    holder = threading.Thread(target=hold, daemon=True)
    holder.start()
    try:
        assert opened.wait(60.0), "the session's view did not open"
        seen: dict[str, Any] = {}
        upstream = urllib.parse.quote(f"{ws_base}/admin/view/{token}/ws", safe="")
        for who in ("admin", "outsider"):
            # The researcher logs in on the login page (the cookie then rides the websocket's handshake).
            ctx = admin_context(browser, live_server) if who == "admin" else browser.new_context()
            try:
                pg = ctx.new_page()
                counts = {"closed": 0, "frames": 0}

                def on_ws(ws, c=counts) -> None:
                    ws.on("close", lambda _w: c.__setitem__("closed", c["closed"] + 1))
                    ws.on("framereceived", lambda _f: c.__setitem__("frames", c["frames"] + 1))

                pg.on("websocket", on_ws)
                pg.goto(f"{live_server.base_url}/viser-client/?websocket={upstream}")
                pg.wait_for_timeout(8000)
                seen[who] = dict(counts)
            finally:
                ctx.close()
        print("spectator websockets closed:", seen)
        assert seen["admin"]["closed"] == 0 and seen["admin"]["frames"] > 0, "the admin watches the scene"
        assert seen["outsider"]["closed"] > 0 and seen["outsider"]["frames"] == 0, "the outsider gets nothing"
    finally:
        stop.set()
        holder.join(10.0)
