"""``tgld bench view``: what one session's driving view costs its render thread, per mirror setting, side by side.

One ``web_ui.view.SessionView`` on 127.0.0.1 with the page's view clients
connected (headless viser websockets that take every message and draw
nothing, on a thread of their own): its main view, plus its three mirrors
unless the setting is ``off``. The world of the default scenario moves on
at the render rate (60 Hz) for ``frames`` updates, paced in real time as the
render pump would get them. Two CPU figures per update: the calling thread's
in ``update`` (``time.thread_time``: the render pump's share, which holds the
GIL against the session's tick), and the whole view's, every thread of this
process but the bench's clients (the render thread plus viser's event loop,
which serializes, compresses and sends the messages, from ``/proc``).
Printed per setting: both, the client drawings sent, and the ratios to the
first setting.

Unlike ``tgld bench server --views`` this does not depend on how much CPU
the machine has left: it counts the work, not the time it waited for. (The
server bench on a saturated machine measures the share the server got.)
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import os
import threading
import time
from dataclasses import dataclass

from server.benches._server_clients import MAIN_VIEW_ONLY, VIEW_ROLES, viser_camera_message
from server.benches.server import MirrorSetting, parse_mirror_settings

logger = logging.getLogger(__name__)

HELP = "CPU of one session's view per update (main view and mirrors), per mirror setting, side by side."

RENDER_HZ = 60.0
"""The render rate the updates come at (the sim rate, the server's default render rate) [Hz]."""
CONNECT_TIMEOUT_S = 10.0
"""Longest wait for the clients to connect [s]."""
MAX_FRAMES = 36_000
"""Refuse longer runs (10 min at 60 Hz)."""


@dataclass(frozen=True, slots=True)
class ViewRow:
    """The figures of one mirror setting."""

    mirrors: str
    """The setting's label ("10 Hz", "off")."""
    frames: int
    """Updates drawn."""
    cpu_ms_per_update: float
    """CPU time of one update on the calling thread, mean [ms]."""
    cpu_pct_at_render_rate: float
    """That CPU at ``RENDER_HZ`` updates a second, in % of one core."""
    view_cpu_ms_per_update: float
    """CPU time of the whole view per update, mean [ms]: every thread of the process but the bench's
    clients (the render thread and viser's event loop and thread pool) over the timed updates."""
    client_drawings: int
    """Client drawings sent (a client's meshes and camera, once per frame it was drawn in)."""


def thread_cpu_s(native_id: int) -> float:
    """CPU time (user + system) of one thread of this process so far [s] (``/proc/self/task/TID/stat``)."""
    stat = open(f"/proc/self/task/{native_id}/stat").read()
    fields = stat[stat.rindex(")") + 2 :].split()  # after the command name, which may hold spaces
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def measure_one(setting: MirrorSetting, frames: int) -> ViewRow:
    """One view, its clients of ``setting``, ``frames`` updates paced at ``RENDER_HZ``."""
    import viser
    import websockets
    from websockets.typing import Subprotocol

    from tgld.scenario import initial_world, load_scenario
    from tgld.sim import step
    from web_ui.view import MIRROR_HZ, ROLE_PATH_PREFIX, SessionView

    world = initial_world(load_scenario())
    view = SessionView(world.params.road, mirror_hz=setting.rate_hz or MIRROR_HZ)
    roles = VIEW_ROLES if setting.on else MAIN_VIEW_ONLY
    loop = asyncio.new_event_loop()
    clients = threading.Thread(target=loop.run_forever, name="bench-view-clients", daemon=True)
    clients.start()

    stop = asyncio.Event()

    async def client(role: str) -> None:
        async with websockets.connect(
            f"ws://127.0.0.1:{view.port}{ROLE_PATH_PREFIX}{role}",
            subprotocols=[Subprotocol(f"viser-v{viser.__version__}")],
            max_queue=None,
            max_size=None,
        ) as ws:
            await ws.send(viser_camera_message())

            async def drain() -> None:
                async for _frame in ws:
                    pass

            reader = asyncio.ensure_future(drain())
            await stop.wait()
            reader.cancel()

    tasks = [asyncio.run_coroutine_threadsafe(client(r), loop) for r in roles]
    try:
        deadline = time.monotonic() + CONNECT_TIMEOUT_S
        while sum(view.role_count(r) for r in set(roles)) < len(roles):
            if time.monotonic() > deadline:
                raise TimeoutError(f"the view's {len(roles)} clients did not connect within {CONNECT_TIMEOUT_S} s")
            time.sleep(0.02)
        worlds = [world]
        for _ in range(frames):
            worlds.append(step(worlds[-1], {}, 1.0 / RENDER_HZ))
        drawings0 = view.client_frames
        cpu_s = 0.0
        assert clients.native_id is not None
        others0 = time.process_time() - thread_cpu_s(clients.native_id)
        t0 = time.perf_counter()
        for k, w in enumerate(worlds[1:]):
            c0 = time.thread_time()
            view.update(w, {"phase": "driving", "speed_mps": w.vehicle("HV1").speed_mps})
            cpu_s += time.thread_time() - c0
            time.sleep(max(0.0, t0 + (k + 1) / RENDER_HZ - time.perf_counter()))
        # Let viser's loop send the last frames before the view's CPU is read.
        time.sleep(2.0 / RENDER_HZ)
        view_cpu_s = time.process_time() - thread_cpu_s(clients.native_id) - others0
        drawings = view.client_frames - drawings0
    finally:
        # The clients close first (the view's server still answers their close), then the view.
        loop.call_soon_threadsafe(stop.set)
        for t in tasks:
            try:
                t.result(CONNECT_TIMEOUT_S)
            except Exception as err:  # a client that failed to connect: the TimeoutError above says so
                logger.debug("bench view client ended with %r", err)
        deadline = time.monotonic() + CONNECT_TIMEOUT_S
        while view.client_count() and time.monotonic() < deadline:
            time.sleep(0.02)
        loop.call_soon_threadsafe(loop.stop)
        clients.join(CONNECT_TIMEOUT_S)
        view.close()
    per_update_ms = 1e3 * cpu_s / frames
    return ViewRow(
        setting.label,
        frames,
        per_update_ms,
        100.0 * per_update_ms * RENDER_HZ / 1e3,
        1e3 * view_cpu_s / frames,
        drawings,
    )


def measure(settings: tuple[MirrorSetting, ...], frames: int) -> list[ViewRow]:
    """Every setting, one after the other, in this process."""
    if not 1 <= frames <= MAX_FRAMES:
        raise ValueError(f"frames must be in 1..{MAX_FRAMES}, got {frames}")
    return [measure_one(s, frames) for s in settings]


def register(parser: argparse.ArgumentParser) -> None:
    """Options of ``tgld bench view``."""
    parser.add_argument(
        "--mirror-hz",
        default="60,10,off",
        help="comma-separated mirror settings, each a drawing rate [Hz] or 'off' (default 60,10,off)",
    )
    parser.add_argument("--frames", type=int, default=600, help="updates per setting (default 600: 10 s at 60 Hz)")


def run(args: argparse.Namespace) -> int:
    """Measure and print a table and the ratios to the first setting."""
    rows = measure(parse_mirror_settings(args.mirror_hz), args.frames)
    print(
        f"{'mirrors':>8} {'frames':>7} {'cpu ms/update':>14} {'cpu % at 60 Hz':>15} {'view ms/update':>15} "
        f"{'view % at 60 Hz':>16} {'client drawings':>16}"
    )
    for r in rows:
        print(
            f"{r.mirrors:>8} {r.frames:>7d} {r.cpu_ms_per_update:>14.3f} {r.cpu_pct_at_render_rate:>15.1f} "
            f"{r.view_cpu_ms_per_update:>15.3f} {100.0 * r.view_cpu_ms_per_update * RENDER_HZ / 1e3:>16.1f} "
            f"{r.client_drawings:>16d}"
        )
    first = rows[0]
    for r in rows[1:]:
        print(
            f"mirrors {r.mirrors} / {first.mirrors}: cpu per update "
            f"{r.cpu_ms_per_update / first.cpu_ms_per_update:.2f}x, view per update "
            f"{r.view_cpu_ms_per_update / first.view_cpu_ms_per_update:.2f}x, client drawings "
            f"{r.client_drawings / first.client_drawings:.2f}x"
        )
    print(
        "cpu = the calling thread's CPU time in SessionView.update (the render pump's share); view = every "
        f"thread of the process but the bench's clients (with viser's event loop); load average "
        f"{os.getloadavg()[0]:.2f}"
    )
    return 0
