"""Synthetic human drivers: they stand in for participants in ``tgld simulate`` and in tests.

The model has two layers, each tied to a published idea and none tuned to
produce a result:

1. **Car following by style.** A driving style gamma in [0, 1] (0.3
   defensive, 0.5 normal, 0.7 aggressive; paper eq. (4)) sets the
   parameters of the ACC model (IDM blended with the constant-acceleration
   heuristic, Kesting, Treiber & Helbing 2010, coolness 0.99). The time headway follows Ji et al. (TR-C 2023),
   T = 1 + 1.5 (1 - gamma) s; desired speed, acceleration, comfortable
   deceleration and jam gap scale linearly with aggressiveness around
   HighwayEnv's defaults (see ``style_idm``).

2. **Reaction to the SV's blinker by trust.** Trust in automation is the
   willingness to rely on it (Lee & See 2004); a driver who relies on the
   AV commits to a response, one who does not keeps monitoring and
   hedging. The paper's estimator (eq. 15) reads trust exactly as the
   share of decisive (forward/backward) behaviour. So a latent trust
   tau in [0, 1] sets:
   - the reaction delay after the blinker comes into view,
     0.8 + 1.6 (1 - tau) s, with log-normal jitter;
   - the decisiveness of the response, d = 0.3 + 0.7 tau, the weight
     the driver gives to the chosen manoeuvre (yield: follow the SV as
     if it were already the leader; pass: press on to close the gap);
   - hesitation: the response is re-decided at a hazard rate of
     0.5 (1 - tau) per second;
   - longitudinal noise: an Ornstein-Uhlenbeck acceleration with
     sigma = 0.1 + 0.5 (1 - tau) m/s^2 and a 1 s correlation time.
   Whether to yield or to pass depends on the situation and the style,
   not on trust: the driver yields when the SV is ahead by more than a
   style-dependent margin (aggressive drivers want a larger margin), with
   a logistic spread of 5 m.

The intended acceleration reaches the car through a first-order lag of
0.4 s (foot and pedal) whose rate is bounded by a style-dependent comfort
jerk (0.8 + 2.0 gamma m/s^3: 1.4 defensive, 2.2 aggressive), raised to an
emergency bound only when car following asks for harder than comfortable
braking. A plain lag turned each step change of intent (a response
starting, a re-decision) into a jerk of (delta a) / 0.4 s, about 5 m/s^3;
the paper's drivers peak at 2.47 m/s^3 (Fig. 6). Jerk bounds, delays and
speeds come from a population file (``tgld.population``); the numbers above
are the default population's, and docs/drivers.md gives their sources.
A population may also let trust shift the willingness to yield.

State in, state out: ``driver_step`` returns the command and the new
state; randomness comes from the injected generator.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace

import numpy as np

from tgld.errors import ParameterError
from tgld.idm import IdmParams, idm_accel_mps2
from tgld.population import Population, load_population
from tgld.sim import World, bumper_gap_m, idm_for
from tgld.vehicle import BLINKER_LEFT, ROLE_HV, ROLE_SV, Command

GAMMA_DEFENSIVE = 0.3
GAMMA_NORMAL = 0.5
GAMMA_AGGRESSIVE = 0.7

RESPONSE_NONE = 0
RESPONSE_YIELD = -1
RESPONSE_PASS = 1


@dataclass(frozen=True, slots=True)
class DriverParams:
    """A synthetic driver: style, latent trust, and the parameters they imply."""

    gamma: float
    """Driving style factor gamma [-], paper eq. (4)."""
    trust: float
    """Latent trust tau in the AV [-], in [0, 1]."""
    idm: IdmParams
    """Car-following parameters implied by the style."""
    notice_range_m: float = 100.0
    """The blinker is noticed when the SV is within this distance [m]."""
    reaction_base_s: float = 0.8
    """Reaction delay of a fully trusting driver [s]."""
    reaction_trust_s: float = 1.6
    """Extra delay of a fully distrusting driver [s]."""
    yield_margin_m: float = 0.0
    """SV lead over the HV above which the driver tends to yield [m]."""
    yield_spread_m: float = 5.0
    """Logistic spread of the yield decision [m]."""
    pass_idm: IdmParams | None = None
    """Car following while pressing on past the SV (``make_driver`` sets it)."""
    noise_tau_s: float = 1.0
    """Correlation time of the acceleration noise [s]."""
    max_response_s: float = 10.0
    """A response is given up after this long [s]."""
    actuation_lag_s: float = 0.4
    """First-order lag between intended and realised acceleration (foot and pedal) [s]."""
    reaction_log_sd: float = 0.2
    """Std of the log of the reaction delay's multiplicative jitter [-]."""
    decisiveness_base: float = 0.3
    """Decisiveness at tau = 0 [-]."""
    decisiveness_trust: float = 0.7
    """Extra decisiveness per unit tau [-]."""
    hesitation_max_per_s: float = 0.5
    """Hazard of re-deciding at tau = 0 [1/s]."""
    noise_base_mps2: float = 0.1
    """Noise std at tau = 1 [m/s^2]."""
    noise_distrust_mps2: float = 0.5
    """Extra noise std at tau = 0 [m/s^2]."""
    comfort_jerk_mps3: float = 1.8
    """Bound on the rate of change of the realised acceleration in normal driving [m/s^3]."""
    emergency_jerk_mps3: float = 10.0
    """The bound when car following asks for harder than comfortable braking [m/s^3]."""

    @property
    def decisiveness(self) -> float:
        """Weight of the chosen response, base + trust * tau (default 0.3 + 0.7 tau) [-]."""
        return self.decisiveness_base + self.decisiveness_trust * self.trust

    @property
    def hesitation_rate_per_s(self) -> float:
        """Hazard of re-deciding the response, max (1 - tau) (default 0.5 (1 - tau)) [1/s]."""
        return self.hesitation_max_per_s * (1.0 - self.trust)

    @property
    def noise_sigma_mps2(self) -> float:
        """Stationary std of the acceleration noise, base + distrust (1 - tau) (default 0.1 + 0.5 (1 - tau)) [m/s^2]."""
        return self.noise_base_mps2 + self.noise_distrust_mps2 * (1.0 - self.trust)


def style_idm(gamma: float) -> IdmParams:
    """IDM parameters for style ``gamma`` (0 most defensive, 1 most aggressive)."""
    if not 0.0 <= gamma <= 1.0:
        raise ParameterError(f"gamma: must be in [0, 1], got {gamma!r}")
    return IdmParams(
        desired_speed_mps=15.0 + 10.0 * (gamma - 0.5),  # 13 / 15 / 17 m/s at 0.3 / 0.5 / 0.7
        time_headway_s=1.0 + 1.5 * (1.0 - gamma),  # Ji et al. 2023: 2.05 / 1.75 / 1.45 s
        min_gap_m=2.0 + 4.0 * (1.0 - gamma),  # 4.8 / 4.0 / 3.2 m
        accel_mps2=1.0 + 2.0 * gamma,  # 1.6 / 2.0 / 2.4 m/s^2
        comfort_decel_mps2=1.5 + 2.0 * gamma,  # 2.1 / 2.5 / 2.9 m/s^2
        # ACC model (Kesting et al. 2010): a person eases off at a short but safe gap instead of
        # braking as plain IDM would (that produced -12 m/s^2 demands at the paper's start).
        coolness=0.99,
    )


def make_driver(
    gamma: float, trust: float, population: Population | None = None, rng: np.random.Generator | None = None
) -> DriverParams:
    """A synthetic driver of style ``gamma`` and latent trust ``trust`` from ``population``.

    ``population`` defaults to the default population file (``tgld.population.DEFAULT_POPULATION``).
    With ``rng``, the driver's jerk bound is drawn log-normally around the style median (drivers
    differ); without, it is the median.
    """
    if not 0.0 <= trust <= 1.0:
        raise ParameterError(f"trust: must be in [0, 1], got {trust!r}")
    pop = population if population is not None else _default_population()
    # Car following by style (style_idm, the trust estimator's reference model too); the desired
    # speed comes from the population, calibrated to the paper's group speeds (docs/drivers.md).
    idm = replace(
        style_idm(gamma),
        desired_speed_mps=pop.desired_speed_base_mps + pop.desired_speed_per_gamma_mps * (gamma - 0.5),
    )
    pass_idm = replace(idm, time_headway_s=0.5 * idm.time_headway_s, desired_speed_mps=idm.desired_speed_mps + 3.0)
    # Aggressive drivers want the SV further ahead before they give way; a population may let
    # trust shift that margin (cooperative: negative shift, exploiting: positive).
    margin = pop.yield_margin_per_gamma_m * (gamma - 0.5) + pop.yield_trust_shift_m * (trust - 0.5)
    return DriverParams(
        gamma=gamma,
        trust=trust,
        idm=idm,
        notice_range_m=pop.notice_range_m,
        reaction_base_s=pop.reaction_base_s,
        reaction_trust_s=pop.reaction_distrust_s,
        yield_margin_m=margin,
        yield_spread_m=pop.yield_spread_m,
        pass_idm=pass_idm,
        noise_tau_s=pop.noise_correlation_s,
        max_response_s=pop.max_response_s,
        actuation_lag_s=pop.actuation_lag_s,
        reaction_log_sd=pop.reaction_log_sd,
        decisiveness_base=pop.decisiveness_base,
        decisiveness_trust=pop.decisiveness_trust,
        hesitation_max_per_s=pop.hesitation_rate_per_s,
        noise_base_mps2=pop.noise_base_mps2,
        noise_distrust_mps2=pop.noise_distrust_mps2,
        comfort_jerk_mps3=(pop.comfort_jerk_base_mps3 + pop.comfort_jerk_per_gamma_mps3 * gamma)
        * (math.exp(pop.comfort_jerk_log_sd * rng.standard_normal()) if rng is not None else 1.0),
        emergency_jerk_mps3=pop.emergency_jerk_mps3,
    )


@functools.cache
def _default_population() -> Population:
    """The default population file, read once per process (the one data file drivers load)."""
    return load_population()


@dataclass(frozen=True, slots=True)
class DriverState:
    """What the synthetic driver remembers between ticks."""

    noticed_t_s: float | None = None
    """When the blinker was noticed [s]."""
    react_at_t_s: float | None = None
    """When the response starts [s]."""
    response: int = RESPONSE_NONE
    """RESPONSE_NONE, RESPONSE_YIELD or RESPONSE_PASS."""
    response_t_s: float | None = None
    """When the current response started [s]."""
    engaged_t_s: float | None = None
    """When the first response started [s]; re-deciding does not reset it."""
    noise_mps2: float = 0.0
    """Current value of the OU acceleration noise [m/s^2]."""
    done: bool = False
    """True once the interaction is over (merge done, or given up)."""
    accel_mps2: float = 0.0
    """Realised (lagged) acceleration command [m/s^2]."""


def _choose_response(p: DriverParams, sv_x_m: float, hv_x_m: float, rng: np.random.Generator) -> int:
    lead_m = sv_x_m - hv_x_m
    z = (lead_m - p.yield_margin_m) / p.yield_spread_m
    p_yield = 1.0 / (1.0 + math.exp(-z))
    return RESPONSE_YIELD if rng.random() < p_yield else RESPONSE_PASS


def driver_step(
    p: DriverParams, s: DriverState, world: World, dt_s: float, rng: np.random.Generator
) -> tuple[Command, DriverState]:
    """One tick of the synthetic HV driver: its command and its new state."""
    hv = sv = None
    for v in world.vehicles:
        if v.role == ROLE_HV:
            hv = v
        elif v.role == ROLE_SV:
            sv = v
    if hv is None:
        raise ValueError("world has no HV")
    road = world.params.road
    a = idm_for(world.vehicles, hv, p.idm, road)
    t = world.t_s

    # OU noise, exact discretisation: x' = x e^{-dt/tau} + sigma sqrt(1 - e^{-2dt/tau}) N(0, 1).
    decay = math.exp(-dt_s / p.noise_tau_s)
    noise = s.noise_mps2 * decay + p.noise_sigma_mps2 * math.sqrt(1.0 - decay * decay) * rng.standard_normal()

    noticed, react_at, response, response_t, done = s.noticed_t_s, s.react_at_t_s, s.response, s.response_t_s, s.done
    engaged = s.engaged_t_s
    if sv is not None and not done:
        merged = sv.lane >= 1 and sv.plan is None
        if merged:
            done = True
            response = RESPONSE_NONE
        elif noticed is None:
            if sv.blinker == BLINKER_LEFT and abs(sv.x_m - hv.x_m) <= p.notice_range_m:
                noticed = t
                delay = (p.reaction_base_s + p.reaction_trust_s * (1.0 - p.trust)) * math.exp(
                    p.reaction_log_sd * rng.standard_normal()
                )
                react_at = t + delay
        elif response == RESPONSE_NONE:
            if react_at is not None and t >= react_at:
                response, response_t = _choose_response(p, sv.x_m, hv.x_m, rng), t
                engaged = t if engaged is None else engaged
        else:
            # Give up after max_response_s from the first response (a hesitant re-decision does not
            # restart the clock): two drivers each waiting for the other would deadlock otherwise.
            if engaged is not None and t - engaged > p.max_response_s:
                response, done = RESPONSE_NONE, True
            elif rng.random() < p.hesitation_rate_per_s * dt_s:
                response, response_t = _choose_response(p, sv.x_m, hv.x_m, rng), t
        if response == RESPONSE_YIELD and sv.x_m > hv.x_m:
            # Give way: follow the SV as if it were already the leader, braking no harder than
            # comfortably (a yield is a courtesy; emergencies come from the real leader's IDM).
            a_yield = idm_accel_mps2(p.idm, hv.speed_mps, bumper_gap_m(hv, sv), sv.speed_mps, sv.accel_mps2)
            a_yield = max(a_yield, -p.idm.comfort_decel_mps2)
            a = min(a, (1.0 - p.decisiveness) * a + p.decisiveness * a_yield)
        elif response == RESPONSE_PASS:
            # Press on: close up to the real leader with a shorter headway and a higher speed.
            if p.pass_idm is None:
                raise ValueError("DriverParams.pass_idm is unset (make_driver sets it)")
            a_pass = idm_for(world.vehicles, hv, p.pass_idm, road)
            a = (1.0 - p.decisiveness) * a + p.decisiveness * a_pass
    # Foot and pedal: a first-order lag whose rate is bounded by the comfort jerk, so a step change
    # of intent becomes a ramp (paper Fig. 6: HV max jerk <= 2.47 m/s^3). Braking harder than
    # comfortable gets the emergency bound, so a real hazard is not met at comfort jerk.
    lag = 1.0 - math.exp(-dt_s / p.actuation_lag_s)
    target = a + noise
    j_max = p.emergency_jerk_mps3 if a < -p.idm.comfort_decel_mps2 else p.comfort_jerk_mps3
    step = min(max((target - s.accel_mps2) * lag, -j_max * dt_s), j_max * dt_s)
    a_out = s.accel_mps2 + step
    new_state = DriverState(noticed, react_at, response, response_t, engaged, noise, done, a_out)
    return Command(accel_mps2=a_out), new_state
