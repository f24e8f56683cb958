"""One driver per session: the newest participant connection takes over the drive.

When a second tab (or a reloaded page whose old socket lingers) opens the
websocket of a session, the newest connection drives: the older connection
is told ``{"type": "superseded", "message": TAKEN_OVER_MESSAGE}`` and closed
with ``WS_CLOSE_SUPERSEDED``, and anything it still sends is dropped, so an
idle old tab's heartbeats can no longer release the new tab's keys. The old
page shows the message and stops reconnecting (it offers to drive there
again, which is a new connection and takes over in turn).

The seats live in the web process, on the event loop (every call is from
it, so no lock is needed), keyed by the session's token.
"""

from __future__ import annotations

import asyncio
import re
import uuid
from dataclasses import dataclass, field

from fastapi import WebSocket
from starlette.types import Message

WS_CLOSE_SUPERSEDED = 4409
"""Close code of a connection another tab of the same session has taken over."""
TAKEN_OVER_MESSAGE = "This session continues in another tab."
"""What the older tab shows."""
CONNECTION_ID_PARAM = "page"
"""Websocket search parameter that carries the page load's connection id."""
_CONNECTION_ID = re.compile(r"[0-9a-f]{16,64}")


def connection_id_from(value: str | None) -> str:
    """The page's connection id when it is well formed (16-64 lowercase hex digits), else a new one.

    A client that sends none (a script, an old page) still gets one id per connection.
    """
    if value is not None and _CONNECTION_ID.fullmatch(value):
        return value
    return uuid.uuid4().hex


@dataclass(eq=False, slots=True)
class Seat:
    """One participant connection's claim on its session's drive."""

    connection_id: str
    """The page load's id."""
    websocket: WebSocket
    """The connection, so a newer one can tell it and close it."""
    superseded: bool = False
    """A newer connection has taken over: this one's messages are dropped."""
    taken_over: asyncio.Event = field(default_factory=asyncio.Event)
    """Set with ``superseded``: the connection's handler stops reading at once (``receive``)."""

    async def receive(self) -> Message | None:
        """The connection's next frame (the ASGI message: text, bytes or a disconnect), or None once a
        newer connection has taken over. The handler judges the frame (``participant_ws``).

        The handler ends as soon as it is taken over, without waiting for the old page to answer
        the close, so the session counts one connection again at once.
        """
        if self.taken_over.is_set():
            return None
        recv = asyncio.ensure_future(self.websocket.receive())
        stop = asyncio.ensure_future(self.taken_over.wait())
        try:
            done, _ = await asyncio.wait((recv, stop), return_when=asyncio.FIRST_COMPLETED)
        except BaseException:  # the handler itself is cancelled
            recv.cancel()
            stop.cancel()
            raise
        stop.cancel()
        if recv in done:
            return recv.result()
        recv.cancel()
        return None


class DriverSeats:
    """Which connection drives each session (by token)."""

    def __init__(self) -> None:
        self._seats: dict[str, Seat] = {}

    def claim(self, token: str, seat: Seat) -> Seat | None:
        """``seat`` drives ``token``'s session now; the seat it took over (marked superseded), if any."""
        prev = self._seats.get(token)
        self._seats[token] = seat
        if prev is not None and prev is not seat:
            prev.superseded = True
            prev.taken_over.set()
            return prev
        return None

    def release(self, token: str, seat: Seat) -> None:
        """``seat``'s connection closed; it gives up the drive if it still holds it."""
        if self._seats.get(token) is seat:
            del self._seats[token]

    def holder(self, token: str) -> Seat | None:
        """The seat that drives ``token``'s session, if any."""
        return self._seats.get(token)


async def hand_over(prev: Seat) -> None:
    """Tell the connection ``prev`` that another tab has taken over, and close it."""
    try:
        await prev.websocket.send_json({"type": "superseded", "message": TAKEN_OVER_MESSAGE})
        await prev.websocket.close(code=WS_CLOSE_SUPERSEDED, reason=TAKEN_OVER_MESSAGE)
    except (RuntimeError, OSError):
        pass  # it closed on its own meanwhile (a reload): nothing to tell


SEATS = DriverSeats()
"""The web process's seats (tokens are unique across sessions, so one registry serves every app)."""
