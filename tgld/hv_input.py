"""From a participant's keys or pedals to an HV command.

Pedals ramp instead of jumping (docs/protocol_server.md, "The participant's
drive"). Every pedal has a target: 1 while its key is held and 0 otherwise,
or the position of an analog pedal (gamepad trigger, wheel pedal). The pedal
moves towards its target at most at its press rate when rising and at
``release_rate_per_s`` when falling, so a short tap is gentle, a long press
is firm and a full stop needs a deliberate hold, and no input device brakes
harder or sooner than another: the same ramp and the same position-to-
acceleration map apply to keys and axes alike. Lane changes are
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
    """How pedals map to acceleration and how fast they may move (keys and analog axes alike).

    The rates are our choice (the paper's participants had a real pedal
    box); the accelerations they reach are from the literature, see
    docs/protocol_server.md, "Pedals".
    """

    throttle_press_rate_per_s: float = 0.5
    """Rise rate of the throttle [1/s]: full throttle after a 2 s hold (the jerk is 1.5 m/s^3)."""
    brake_press_rate_per_s: float = 0.425
    """Rise rate of the brake [1/s]: a 1 s hold reaches 3.4 m/s^2, the deceleration AASHTO's stopping sight
    distance takes as comfortable for most drivers; full braking after 2.35 s (the jerk is 3.4 m/s^3)."""
    release_rate_per_s: float = 2.0
    """Fall rate of a released pedal [1/s]: a foot lifts off a fully pressed pedal in 0.5 s."""
    full_throttle_accel_mps2: float = 3.0
    """Acceleration at full throttle [m/s^2]: the paper's IDM comfortable acceleration a."""
    full_brake_decel_mps2: float = 8.0
    """Deceleration at full brake [m/s^2]: an emergency stop on dry asphalt (about 0.8 g)."""
    coast_decel_mps2: float = 0.3
    """Rolling and air drag with no pedal [m/s^2]."""


@dataclass(frozen=True, slots=True)
class PedalState:
    """Pedal positions, each in [0, 1]."""

    throttle: float = 0.0
    """Throttle position [-]."""
    brake: float = 0.0
    """Brake position [-]."""


def _toward(value: float, target: float, rise_per_s: float, fall_per_s: float, dt_s: float) -> float:
    """``value`` moved towards ``target`` (both in [0, 1]) by at most one step of the rates."""
    if target > value:
        return min(target, value + rise_per_s * dt_s)
    return max(target, value - fall_per_s * dt_s)


def pedal_target(key_held: bool, analog: float | None) -> float:
    """Where a pedal is heading: the analog position when there is one, else 1 for a held key, 0 otherwise."""
    if analog is not None:
        return min(max(float(analog), 0.0), 1.0)
    return 1.0 if key_held else 0.0


def update_pedals(
    state: PedalState,
    held: frozenset[str],
    analog_throttle: float | None,
    analog_brake: float | None,
    dt_s: float,
    params: PedalParams,
) -> PedalState:
    """Pedal positions after ``dt_s`` with these keys held and these analog values.

    An analog value, when given, is its pedal's target instead of the key;
    either way the pedal moves at the same rates.
    """
    throttle = _toward(
        state.throttle,
        pedal_target(bool(held & THROTTLE_KEYS), analog_throttle),
        params.throttle_press_rate_per_s,
        params.release_rate_per_s,
        dt_s,
    )
    brake = _toward(
        state.brake,
        pedal_target(bool(held & BRAKE_KEYS), analog_brake),
        params.brake_press_rate_per_s,
        params.release_rate_per_s,
        dt_s,
    )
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
