"""Replay of a stored trial in a viser view, for the researcher: every stored tick, at real time, looped.

The samples table holds every vehicle's state at every tick. ``trial_frames``
turns one trial's samples back into ``World`` snapshots. Body sizes and the
simulation parameters come from the scenario, because the samples do not
store them. A ``Replay`` then draws those snapshots on its own
``SessionView``, in the web process, from a thread paced to an injected
clock.

Load: a replay draws at ``REPLAY_HZ`` (30 Hz, half the sim rate), in the web
process. Replays use the last ``REPLAY_PORTS`` ports of the view range
(``TGLD_VISER_PORT_BASE`` + 14 and + 15, inside what docker-compose maps), so
at most two run at once; starting another closes the oldest. A replay closes
by itself after ``REPLAY_LIFETIME_S``.
"""

from __future__ import annotations

import itertools
import logging
import threading
from collections.abc import Callable
from typing import Any

from sqlalchemy import Engine, select
from sqlalchemy.orm import Session

from server.clock import Clock
from server.models import Sample, Trial
from tgld.scenario import Scenario, initial_world
from tgld.sim import World
from tgld.vehicle import ROLE_HV, Vehicle

logger = logging.getLogger(__name__)

REPLAY_HZ = 30.0
"""Frames drawn per second of trial time [Hz]."""
REPLAY_PORT_OFFSETS = (14, 15)
"""Offsets from ``TGLD_VISER_PORT_BASE`` of the replay views' ports (one replay each)."""
REPLAY_LIFETIME_S = 600.0
"""A replay closes after this long [s]."""
LOOP_PAUSE_S = 2.0
"""Pause on the last frame before the replay starts again [s]."""
DEFAULT_SIZE_M = (4.8, 1.9)
"""Body length and width of a vehicle the scenario does not have [m]."""


class NoSuchTrialError(LookupError):
    """No stored trial has this id, or it has no samples."""


def trial_frames(engine: Engine, trial_id: str, scenario: Scenario) -> tuple[Trial, list[World]]:
    """The trial's row and one ``World`` per stored tick, in tick order."""
    template = initial_world(scenario)
    sizes = {v.vid: (v.length_m, v.width_m) for v in template.vehicles}
    with Session(engine) as db:
        trial = db.get(Trial, trial_id)
        if trial is None:
            raise NoSuchTrialError(f"no trial {trial_id!r}")
        db.expunge(trial)
        rows = db.execute(
            select(Sample.__table__).where(Sample.trial_id == trial_id).order_by(Sample.tick, Sample.vid)
        ).all()
    if not rows:
        raise NoSuchTrialError(f"trial {trial_id!r} has no samples")

    def vehicle(r: Any) -> Vehicle:
        length_m, width_m = sizes.get(r.vid, DEFAULT_SIZE_M)
        return Vehicle(
            vid=r.vid,
            role=r.role,
            x_m=r.x_m,
            y_m=r.y_m,
            speed_mps=r.speed_mps,
            accel_mps2=r.accel_mps2,
            jerk_mps3=r.jerk_mps3,
            heading_rad=r.heading_rad,
            lane=r.lane,
            target_lane=r.target_lane,
            blinker=r.blinker,
            length_m=length_m,
            width_m=width_m,
        )

    frames = []
    for tick, group in itertools.groupby(rows, key=lambda r: r.tick):
        tick_rows = list(group)
        frames.append(
            World(
                t_s=tick_rows[0].t_s, tick=tick, vehicles=tuple(vehicle(r) for r in tick_rows), params=template.params
            )
        )
    return trial, frames


class Replay:
    """Draws a trial's frames on a view at real time, looping, until closed."""

    def __init__(self, trial_id: str, label: str, frames: list[World], view: Any, clock: Clock) -> None:
        self.trial_id = trial_id
        self.label = label
        self.frames = frames
        self.view = view
        self.clock = clock
        self.requested_port = 0
        """The port asked of the view (viser moves on to the next free one; ``port`` is the real one)."""
        self.started_s = clock.now()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        dt = frames[-1].t_s - frames[0].t_s
        self.duration_s = dt
        self._stride = max(1, round(len(frames) / max(dt * REPLAY_HZ, 1.0))) if dt > 0 else 1

    @property
    def port(self) -> int:
        return self.view.port

    def draw(self, index: int) -> None:
        """Draw frame ``index`` (of every ``stride``-th stored frame) with its HUD."""
        w = self.frames[index]
        hv = next((v for v in w.vehicles if v.role == ROLE_HV), None)
        t_rel_s = w.t_s - self.frames[0].t_s
        self.view.update(
            w,
            {
                "speed_mps": hv.speed_mps if hv is not None else 0.0,
                "t_s": w.t_s,
                "trial": self.label,
                "instructions": f"{t_rel_s:.1f} s of {self.duration_s:.1f} s, looping",
            },
        )

    def run(self) -> None:
        """The loop: each frame at its trial time, a pause at the end, again; until closed or too old."""
        while not self._stop.is_set() and self.clock.now() - self.started_s < REPLAY_LIFETIME_S:
            t0_clock, t0_trial = self.clock.now(), self.frames[0].t_s
            for i in range(0, len(self.frames), self._stride):
                if self._stop.is_set():
                    return
                self.clock.sleep_until(t0_clock + (self.frames[i].t_s - t0_trial))
                self.draw(i)
            self.clock.sleep_until(self.clock.now() + LOOP_PAUSE_S)
        self.close()

    def start(self) -> None:
        self._thread = threading.Thread(target=self.run, name=f"tgld-replay-{self.trial_id[:8]}", daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Stop the loop and the view."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(5.0)
        self.view.close()


class ReplayRegistry:
    """The open replays, one per port of ``ports``; the oldest closes when another starts."""

    def __init__(
        self,
        engine: Engine,
        scenario: Scenario,
        make_view: Callable[[Scenario, int], Any] | None,
        clock_factory: Callable[[], Clock],
        ports: tuple[int, ...],
    ) -> None:
        self._engine = engine
        self._scenario = scenario
        self._make_view = make_view
        self._clock_factory = clock_factory
        self._ports = ports
        self._lock = threading.Lock()
        self._open: list[Replay] = []

    def start(self, trial_id: str, *, autostart: bool = True) -> Replay:
        """A replay of ``trial_id`` on a new view; ``NoSuchTrialError`` when there is nothing to replay."""
        if self._make_view is None:
            raise RuntimeError("this server runs without views (TGLD_ENABLE_VIEW=false): nothing can be replayed")
        trial, frames = trial_frames(self._engine, trial_id, self._scenario)
        label = f"Replay: {trial.kind or 'trial'} {trial.index} ({trial.condition}, attempt {trial.attempt})"
        with self._lock:
            if len(self._open) >= len(self._ports):
                oldest = self._open.pop(0)
                oldest.close()
            taken = {r.requested_port for r in self._open}
            port = next(p for p in self._ports if p not in taken)
            replay = Replay(trial_id, label, frames, self._make_view(self._scenario, port), self._clock_factory())
            replay.requested_port = port
            self._open.append(replay)
        replay.draw(0)
        if autostart:
            replay.start()
        logger.info(
            "replay of trial %s on port %d (%d frames, %.1f s)", trial_id, replay.port, len(frames), replay.duration_s
        )
        return replay

    def port_of(self, trial_id: str) -> int | None:
        """The view port of the open replay of ``trial_id`` (the newest), or None (the admin's view proxy asks)."""
        with self._lock:
            ports = [r.port for r in self._open if r.trial_id == trial_id]
        return ports[-1] if ports else None

    def close_all(self) -> None:
        with self._lock:
            replays, self._open = self._open, []
        for r in replays:
            r.close()
