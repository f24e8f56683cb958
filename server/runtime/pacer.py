"""The tick pacer: fixed-rate deadlines on an injected clock, with a bounded catch-up.

Tick k is due at ``t0 + k * dt``. The loop sleeps until the deadline and
measures the lateness ``now - deadline``; every tick's lateness is stored
(``tick_timing``). A tick that is late by up to ``max_catchup_ticks`` periods
runs at once, so a short stall is made up by running at most that many ticks
back to back. A tick later than that drops the deadlines it missed: they are
counted (``missed_deadlines``), the schedule is re-based after them, and the
simulation simply advances one ``dt`` per tick. Sim time then falls behind
wall time by the dropped periods; the simulation never jumps and never runs
faster than real time for more than ``max_catchup_ticks`` ticks.
"""

from __future__ import annotations

from dataclasses import dataclass

from server.clock import Clock


@dataclass(frozen=True, slots=True)
class TickTiming:
    """When a tick ran against its deadline."""

    deadline_s: float
    """Deadline on the clock [s]."""
    start_s: float
    """When the tick started [s]."""
    missed: int
    """Deadlines dropped just before this tick."""

    @property
    def lateness_s(self) -> float:
        """Start minus deadline [s]."""
        return self.start_s - self.deadline_s


class TickPacer:
    """Fixed-rate deadlines on a clock, with the bounded catch-up described in the module docstring."""

    def __init__(self, clock: Clock, rate_hz: float, max_catchup_ticks: int) -> None:
        self.clock = clock
        self.rate_hz = rate_hz
        self.dt_s = 1.0 / rate_hz
        self.max_catchup_ticks = max_catchup_ticks
        self.missed_total = 0
        self.reset()

    def reset(self) -> None:
        """Make the next tick due now (after a pause: no catching up)."""
        # Deadlines are base + k / rate, not a running sum, so they do not drift by rounding.
        self._base_s = self.clock.now()
        self._k = 0

    @property
    def next_deadline_s(self) -> float:
        """When the next tick is due [s]."""
        return self._base_s + self._k / self.rate_hz

    def wait(self) -> TickTiming:
        """Sleep until the next deadline; return the timing of the tick about to run."""
        deadline = self.next_deadline_s
        self.clock.sleep_until(deadline)
        now = self.clock.now()
        late_s = now - deadline
        missed = 0
        if late_s > self.max_catchup_ticks * self.dt_s:
            missed = int(late_s // self.dt_s)
            self.missed_total += missed
        self._k += missed + 1
        return TickTiming(deadline, now, missed)
