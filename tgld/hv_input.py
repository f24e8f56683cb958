"""From a participant's keys or pedals to an HV command.

Keyboard pedals ramp instead of jumping (docs/protocol_server.md, "Driving
controls"): a held key moves its pedal towards 1 at ``press_rate_per_s``,
a released one falls back at ``release_rate_per_s``. Analog pedals
(gamepad triggers, wheel pedals) are used as they are. Lane changes are
edge-triggered: a newly pressed left or right key asks for one change.
"""

from __future__ import annotations

from dataclasses import dataclass

from tgld.sim import World
from tgld.vehicle import ROLE_HV, Command

THROTTLE_KEYS = frozenset({"ArrowUp", "KeyW"})
BRAKE_KEYS = frozenset({"ArrowDown", "KeyS"})
LEFT_KEYS = frozenset({"ArrowLeft", "KeyA"})
RIGHT_KEYS = frozenset({"ArrowRight", "KeyD"})
DRIVING_KEYS = THROTTLE_KEYS | BRAKE_KEYS | LEFT_KEYS | RIGHT_KEYS


@dataclass(frozen=True, slots=True)
class PedalParams:
    """How pedals map to acceleration and how keyboard pedals ramp."""

    press_rate_per_s: float = 1.5
    """Rise rate of a held keyboard pedal [1/s] (full travel in 0.67 s)."""
    release_rate_per_s: float = 3.0
    """Fall rate of a released keyboard pedal [1/s]."""
    full_throttle_accel_mps2: float = 3.0
    """Acceleration at full throttle [m/s^2]."""
    full_brake_decel_mps2: float = 8.0
    """Deceleration at full brake [m/s^2]."""
    coast_decel_mps2: float = 0.3
    """Rolling and air drag with no pedal [m/s^2]."""


@dataclass(frozen=True, slots=True)
class PedalState:
    """Pedal positions, each in [0, 1]."""

    throttle: float = 0.0
    """Throttle position [-]."""
    brake: float = 0.0
    """Brake position [-]."""


def _ramp(value: float, held: bool, dt_s: float, p: PedalParams) -> float:
    if held:
        return min(1.0, value + p.press_rate_per_s * dt_s)
    return max(0.0, value - p.release_rate_per_s * dt_s)


def update_pedals(
    state: PedalState,
    held: frozenset[str],
    analog_throttle: float | None,
    analog_brake: float | None,
    dt_s: float,
    params: PedalParams,
) -> PedalState:
    """Pedal positions after ``dt_s`` with these keys held and these analog values.

    An analog value, when given, overrides the keyboard ramp for its pedal.
    """
    throttle = _ramp(state.throttle, bool(held & THROTTLE_KEYS), dt_s, params)
    brake = _ramp(state.brake, bool(held & BRAKE_KEYS), dt_s, params)
    if analog_throttle is not None:
        throttle = min(max(float(analog_throttle), 0.0), 1.0)
    if analog_brake is not None:
        brake = min(max(float(analog_brake), 0.0), 1.0)
    return PedalState(throttle, brake)


def lane_request(prev_held: frozenset[str], held: frozenset[str]) -> int:
    """+1 for a newly pressed left key, -1 for a newly pressed right key, else 0."""
    pressed = held - prev_held
    left, right = bool(pressed & LEFT_KEYS), bool(pressed & RIGHT_KEYS)
    if left == right:
        return 0
    return 1 if left else -1


def pedal_accel_mps2(pedals: PedalState, params: PedalParams) -> float:
    """Acceleration the pedals ask for [m/s^2]; braking wins over throttle."""
    if pedals.brake > 0.0:
        return -pedals.brake * params.full_brake_decel_mps2
    return pedals.throttle * params.full_throttle_accel_mps2 - params.coast_decel_mps2


def hv_command(pedals: PedalState, lane_req: int, world: World, params: PedalParams) -> Command:
    """The HV's command: pedal acceleration plus an optional lane change to an adjacent lane."""
    target = None
    if lane_req:
        hv = next(v for v in world.vehicles if v.role == ROLE_HV)
        if hv.plan is None:
            target = hv.lane + lane_req
    return Command(accel_mps2=pedal_accel_mps2(pedals, params), lane_change_to=target)
