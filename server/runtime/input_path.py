"""The input path: messages from the page, queued by the web side and applied by the loop between two ticks.

Every message is stored with its server receive time and the first tick
that applied it. Between two ticks all messages are applied in order (a
lane-change key pressed and released within one tick still counts). The
dead-man releases every key and pedal when no message has come for
``deadman_timeout_s`` (the page sends a 10 Hz heartbeat).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from tgld.hv_input import PedalState, lane_request


@dataclass(frozen=True, slots=True)
class InputMsg:
    """One input message as received (validated by the route)."""

    held: frozenset[str]
    """Key codes held (``KeyboardEvent.code``)."""
    throttle: float | None
    """Analog throttle in [0, 1], or None for the keyboard ramp."""
    brake: float | None
    """Analog brake in [0, 1], or None."""
    client_ts_ms: float | None
    """The page's timestamp (epoch ms)."""
    seq: int | None
    """The page's sequence number (unique within ``connection_id``)."""
    raw: str
    """The message text."""
    recv_clock_s: float = 0.0
    """Receive time on the runtime clock [s]."""
    recv_unix_ms: float = 0.0
    """Receive time (epoch ms)."""
    connection_id: str | None = None
    """The page load that sent it (the page draws it once per load; reconnects keep it)."""


@dataclass(frozen=True, slots=True)
class TickInputs:
    """The messages one tick applies."""

    msgs: list[InputMsg]
    """In the order they came."""
    lane_request: int
    """+1 (left), -1 (right) or 0: the first newly pressed lane key among them."""


@dataclass(slots=True)
class InputState:
    """What the participant holds, as the loop last applied it."""

    held: frozenset[str] = frozenset()
    """Key codes held."""
    throttle: float | None = None
    """Analog throttle, or None for the keyboard ramp."""
    brake: float | None = None
    """Analog brake, or None."""
    pedals: PedalState = field(default_factory=PedalState)
    """Pedal positions after the ramps."""
    last_input_s: float | None = None
    """Receive time of the last message applied, on the runtime clock [s]."""
    deadman_released: bool = True
    """The dead-man has released the keys (or nothing was pressed since the last release)."""

    def release_keys(self) -> None:
        """Nothing is held any more (the pedals ramp back on their own)."""
        self.held, self.throttle, self.brake = frozenset(), None, None
        self.deadman_released = True

    def release_all(self) -> None:
        """Nothing is held and the pedals are up (a pause: keys held when the link dropped are not held after)."""
        self.release_keys()
        self.pedals = PedalState()

    def drain_idle(self, queue: deque[InputMsg]) -> list[InputMsg]:
        """Take every queued message while no trial steps: the state follows them, nothing applies them."""
        msgs: list[InputMsg] = []
        while queue:
            m = queue.popleft()
            self.held, self.throttle, self.brake = m.held, m.throttle, m.brake
            self.last_input_s = m.recv_clock_s
            msgs.append(m)
        return msgs

    def drain_for_tick(self, queue: deque[InputMsg]) -> TickInputs:
        """Apply every queued message in order for the next tick.

        The first newly pressed lane key among them counts, even when it was
        released again before the tick.
        """
        lane_req = 0
        msgs: list[InputMsg] = []
        prev = self.held
        while queue:
            m = queue.popleft()
            lane_req = lane_req or lane_request(prev, m.held)
            prev = m.held
            self.throttle, self.brake = m.throttle, m.brake
            self.last_input_s = m.recv_clock_s
            msgs.append(m)
        self.held = prev
        if msgs:
            self.deadman_released = False
        return TickInputs(msgs, lane_req)

    def deadman_due(self, now_s: float, timeout_s: float) -> bool:
        """True when keys are held and no message has come for ``timeout_s``: time to release them."""
        return not self.deadman_released and self.last_input_s is not None and now_s - self.last_input_s > timeout_s
