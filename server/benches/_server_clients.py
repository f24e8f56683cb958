"""The bench's synthetic participants (``tgld bench server``): a page's websocket driver and its view clients.

A driver connects to a session's participant websocket, answers the runtime's phases as a page would
(``ready`` at once, ``next`` at a break), and holds keys that change every 0.2-0.6 s, plus the page's
10 Hz heartbeat. With views on, it opens the page's viser clients through the app's token-checked proxy
and takes every message they get (a browser's part of the load, without drawing).
"""

from __future__ import annotations

import asyncio
import json
import time

import numpy as np

HEARTBEAT_S = 0.1
"""The page's heartbeat period [s]."""


async def drive(
    url: str,
    seconds: float,
    seed: int,
    counters: dict[str, int],
    barrier: asyncio.Barrier | None,
    started: asyncio.Event,
    start_timeout_s: float,
    view_roles: tuple[str, ...] = (),
) -> None:
    """One session's synthetic driver: connect, wait until every session drives (``barrier``; None for the
    late session of ``--churn``), then drive for ``seconds``. ``view_roles``: the page's view clients to open
    once the session has a view (none: a headless page)."""
    import websockets

    rng = np.random.default_rng(seed)
    held: list[str] = []
    seq = 0
    driving = asyncio.Event()
    view_task: asyncio.Task | None = None
    async with websockets.connect(url, max_queue=None) as ws:

        async def reader() -> None:
            nonlocal view_task
            async for raw in ws:
                msg = json.loads(raw)
                if msg.get("type") != "state":
                    continue
                if msg.get("viser_port") and view_roles and view_task is None:  # --views: the page's views
                    view_task = asyncio.create_task(drain_views(url, view_roles, counters))
                if msg.get("phase") == "driving":
                    driving.set()
                elif msg.get("phase") == "trial_end":
                    await ws.send(json.dumps({"type": "next"}))
                elif msg.get("phase") == "ready":
                    await ws.send(json.dumps({"type": "ready"}))  # a headless page is ready at once

        async def send() -> None:
            nonlocal seq
            seq += 1
            await ws.send(
                json.dumps(
                    {
                        "type": "input",
                        "held": held,
                        "throttle": None,
                        "brake": None,
                        "client_ts_ms": time.time() * 1e3,
                        "seq": seq,
                    }
                )
            )
            counters["sent"] += 1

        read_task = asyncio.create_task(reader())
        try:
            # A worker process may take seconds to start: the timed part begins when all sessions drive.
            await asyncio.wait_for(driving.wait(), timeout=start_timeout_s)
            if barrier is not None:
                await asyncio.wait_for(barrier.wait(), timeout=start_timeout_s)
                counters.setdefault("t_start_unix_ms", int(time.time() * 1e3))
                started.set()
            t_end = time.monotonic() + seconds
            next_change = time.monotonic() + rng.uniform(0.2, 0.6)
            next_beat = time.monotonic()
            while (now := time.monotonic()) < t_end:
                if now >= next_change:
                    # Mostly throttle on/off, sometimes a brake tap; lane keys only rarely.
                    r = rng.uniform()
                    held = ["ArrowUp"] if not held and r < 0.8 else (["ArrowDown"] if r < 0.9 and not held else [])
                    next_change = now + rng.uniform(0.2, 0.6)
                    await send()
                    next_beat = now + HEARTBEAT_S
                elif now >= next_beat:
                    await send()
                    next_beat = now + HEARTBEAT_S
                await asyncio.sleep(max(0.0, min(next_change, next_beat) - time.monotonic()))
        finally:
            read_task.cancel()
            if view_task is not None:
                view_task.cancel()


VIEW_ROLES = ("main", "rear", "left", "right")
"""The page's view clients: its main view and its three mirrors (``web_ui.view.PARTICIPANT_ROLES``)."""
MAIN_VIEW_ONLY = ("main",)
"""A page without its mirrors (``--mirror-hz off``)."""


async def drain_views(participant_ws_url: str, roles: tuple[str, ...], counters: dict[str, int]) -> None:
    """The page's view clients of ``roles``, through the app's proxy with the session's token, as a browser
    reaches them."""
    base = participant_ws_url.replace("/ws/p/", "/view/", 1)
    await asyncio.gather(*(_drain_view(f"{base}/{role}/ws", counters) for role in roles))


def viser_camera_message() -> bytes:
    """The first camera report of a viser client: what makes viser count it (as a browser's would)."""
    import msgspec
    from viser._messages import ViewerCameraMessage

    camera = ViewerCameraMessage(
        wxyz=(1.0, 0.0, 0.0, 0.0),
        position=(0.0, 0.0, 10.0),
        fov=1.0,
        near=0.1,
        far=1000.0,
        image_height=720,
        image_width=1280,
        look_at=(0.0, 0.0, 0.0),
        up_direction=(0.0, 0.0, 1.0),
    )
    return msgspec.msgpack.encode(camera.as_serializable_dict())


async def _drain_view(url: str, counters: dict[str, int]) -> None:
    """A viser client that takes every scene message and draws nothing (the browser's part of the load)."""
    import viser
    import websockets
    from websockets.typing import Subprotocol

    async with websockets.connect(
        url,
        subprotocols=[Subprotocol(f"viser-v{viser.__version__}")],
        max_queue=None,
        max_size=None,
    ) as view:
        # The browser's first camera report is what makes viser count a client (as a page's view would).
        await view.send(viser_camera_message())
        async for _frame in view:
            counters["view_messages"] = counters.get("view_messages", 0) + 1


async def drive_late(
    url: str,
    seconds: float,
    seed: int,
    counters: dict[str, int],
    started: asyncio.Event,
    start_timeout_s: float,
    view_roles: tuple[str, ...] = (),
) -> None:
    """``--churn``: one more session connects halfway through the timed part (its session loads and its
    drive starts while the others drive) and drives on; what it sends after the timed part is not counted."""
    await started.wait()
    await asyncio.sleep(seconds / 2)
    await drive(url, seconds / 2, seed, counters, None, started, start_timeout_s, view_roles)
