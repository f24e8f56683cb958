"""Scenario files: load, validate, and build the initial world.

A scenario is a TOML file (``data/scenarios/onramp_merge.toml``). pydantic
validates it on load (unknown keys, non-finite numbers, out-of-range values);
cross-field checks (vehicles overlapping, vehicles off the road) follow.
Every problem raises ``ScenarioError`` with the field's path and the reason.
The validated file becomes frozen dataclasses, so the rest of ``tgld``
never sees pydantic.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from tgld.errors import ScenarioError
from tgld.idm import IdmParams
from tgld.road import RAMP_LANE, Road
from tgld.sim import SimParams, World
from tgld.validation import format_validation_error
from tgld.vehicle import Vehicle, VehicleLimits

DEFAULT_SCENARIO_PATH = Path(__file__).resolve().parent.parent / "data" / "scenarios" / "onramp_merge.toml"
"""The shipped default scenario."""

CONTROLLERS = ("tgld", "baseline", "static_trust", "tgld_no_reward", "gap_acceptance")
"""Names of the SV controllers a scenario may select."""

_STRICT = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


class _RoadModel(BaseModel):
    model_config = _STRICT
    lane_width_m: float = Field(gt=2.0, le=6.0)
    n_mainline_lanes: int = Field(ge=1, le=4)
    length_m: float = Field(gt=0.0)
    ramp_start_m: float = Field(ge=0.0)
    merge_start_m: float = Field(ge=0.0)
    ramp_end_m: float = Field(gt=0.0)

    @model_validator(mode="after")
    def _ordered(self) -> _RoadModel:
        if not self.ramp_start_m <= self.merge_start_m < self.ramp_end_m:
            raise ValueError("need ramp_start_m <= merge_start_m < ramp_end_m")
        if self.ramp_end_m > self.length_m:
            raise ValueError("ramp_end_m must not lie beyond length_m")
        return self


class _RatesModel(BaseModel):
    model_config = _STRICT
    sim_hz: float = Field(gt=0.0, le=1000.0)
    decision_hz: float = Field(gt=0.0, le=1000.0)
    trust_hz: float = Field(gt=0.0, le=1000.0)

    @model_validator(mode="after")
    def _divides(self) -> _RatesModel:
        for name in ("decision_hz", "trust_hz"):
            ratio = self.sim_hz / getattr(self, name)
            if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
                raise ValueError(f"{name} must divide sim_hz into a whole number of ticks")
        return self


class _TrialModel(BaseModel):
    model_config = _STRICT
    timeout_s: float = Field(gt=0.0)
    settle_after_merge_s: float = Field(ge=0.0)


class _SvModel(BaseModel):
    model_config = _STRICT
    perception_range_m: float = Field(gt=0.0)
    controller: Literal["tgld", "baseline", "gap_acceptance"]
    lane_change_duration_s: float = Field(ge=2.0, le=8.0)
    intention_x_m: float | None = Field(default=None, ge=0.0)


class _VehicleModel(BaseModel):
    model_config = _STRICT
    vid: str = Field(min_length=1, max_length=16)
    role: Literal["sv", "hv", "av", "lv"]
    lane: int = Field(ge=0)
    x_m: float
    speed_mps: float = Field(ge=0.0, le=60.0)
    length_m: float = Field(default=4.8, gt=0.0, le=20.0)
    width_m: float = Field(default=1.9, gt=0.0, le=3.0)


class _LimitsModel(BaseModel):
    model_config = _STRICT
    max_accel_mps2: float = Field(gt=0.0, le=15.0)
    max_decel_mps2: float = Field(gt=0.0, le=15.0)
    max_jerk_mps3: float = Field(gt=0.0)
    comfort_jerk_mps3: float | None = Field(default=None, gt=0.0)
    emergency_decel_mps2: float = Field(default=3.5, gt=0.0)
    lane_change_duration_s: float = Field(ge=2.0, le=8.0)
    max_speed_mps: float = Field(gt=0.0, le=80.0)


class _LimitsBlock(BaseModel):
    model_config = _STRICT
    av: _LimitsModel
    hv: _LimitsModel


class _IdmModel(BaseModel):
    model_config = _STRICT
    desired_speed_mps: float = Field(gt=0.0)
    time_headway_s: float = Field(gt=0.0)
    min_gap_m: float = Field(ge=0.0)
    accel_mps2: float = Field(gt=0.0)
    comfort_decel_mps2: float = Field(gt=0.0)
    delta: float = Field(gt=0.0)


class _IdmBlock(BaseModel):
    model_config = _STRICT
    av: _IdmModel


class _RandomiseModel(BaseModel):
    model_config = _STRICT
    position_jitter_m: float = Field(ge=0.0, le=50.0)
    speed_jitter_mps: float = Field(ge=0.0, le=10.0)


class _ScenarioModel(BaseModel):
    model_config = _STRICT
    name: str = Field(min_length=1)
    description: str = ""
    road: _RoadModel
    rates: _RatesModel
    trial: _TrialModel
    sv: _SvModel
    vehicles: list[_VehicleModel] = Field(min_length=2)
    limits: _LimitsBlock
    idm: _IdmBlock
    randomise: _RandomiseModel


@dataclass(frozen=True, slots=True)
class VehicleSpec:
    """A vehicle's start state as written in the scenario."""

    vid: str
    """Vehicle id."""
    role: str
    """One of ``tgld.vehicle.ROLES``."""
    lane: int
    """Start lane."""
    x_m: float
    """Start position of the centre [m]."""
    speed_mps: float
    """Start speed [m/s]."""
    length_m: float
    """Body length [m]."""
    width_m: float
    """Body width [m]."""


@dataclass(frozen=True, slots=True)
class Rates:
    """Update rates of the loop."""

    sim_hz: float
    """Physics, logging and render rate [Hz]."""
    decision_hz: float
    """SV controller decision rate [Hz]."""
    trust_hz: float
    """Trust estimator update rate [Hz]."""

    @property
    def dt_s(self) -> float:
        """Physics step [s]."""
        return 1.0 / self.sim_hz

    @property
    def ticks_per_decision(self) -> int:
        """Physics ticks between two SV decisions."""
        return round(self.sim_hz / self.decision_hz)

    @property
    def ticks_per_trust_update(self) -> int:
        """Physics ticks between two trust updates."""
        return round(self.sim_hz / self.trust_hz)


@dataclass(frozen=True, slots=True)
class Scenario:
    """A validated scenario."""

    name: str
    """Scenario name."""
    description: str
    """Free text."""
    sim: SimParams
    """Road, limits and AV IDM."""
    rates: Rates
    """Loop rates."""
    timeout_s: float
    """Trial timeout [s]."""
    settle_after_merge_s: float
    """How long a trial runs on after the merge completes [s]."""
    perception_range_m: float
    """SV perception range [m]."""
    controller: str
    """SV controller name, one of ``CONTROLLERS``."""
    sv_lane_change_duration_s: float
    """Duration of the SV's lane change [s]."""
    vehicles: tuple[VehicleSpec, ...]
    """Start states."""
    position_jitter_m: float
    """Uniform +- jitter of start positions in randomised trials [m]."""
    speed_jitter_mps: float
    """Uniform +- jitter of start speeds in randomised trials [m/s]."""
    intention_x_m: float | None = None
    """SV front position at which its lane-change intention forms and the blinker comes on [m];
    None: each controller's own rule (TGLD: the acceleration lane within reach of its horizon)."""

    @property
    def road(self) -> Road:
        """The road."""
        return self.sim.road

    def spec(self, role: str) -> VehicleSpec:
        """The first vehicle of ``role``."""
        for s in self.vehicles:
            if s.role == role:
                return s
        raise KeyError(role)


def _check_vehicles(m: _ScenarioModel) -> list[str]:
    problems: list[str] = []
    road = m.road
    vs = m.vehicles
    seen: dict[str, int] = {}
    for i, v in enumerate(vs):
        if v.vid in seen:
            problems.append(f"vehicles[{i}].vid: duplicate id {v.vid!r} (also vehicles[{seen[v.vid]}])")
        seen.setdefault(v.vid, i)
        if v.lane > road.n_mainline_lanes:
            problems.append(f"vehicles[{i}].lane: lane {v.lane} does not exist (0..{road.n_mainline_lanes})")
        if v.role == "sv" and v.lane != RAMP_LANE:
            problems.append(f"vehicles[{i}].lane: the SV starts on the ramp (lane 0), got {v.lane}")
        if v.lane == RAMP_LANE and not road.ramp_start_m <= v.x_m + 0.5 * v.length_m < road.ramp_end_m:
            problems.append(
                f"vehicles[{i}].x_m: {v.x_m} m puts it off the ramp ({road.ramp_start_m}..{road.ramp_end_m} m)"
            )
        if not 0.0 <= v.x_m <= road.length_m:
            problems.append(f"vehicles[{i}].x_m: {v.x_m} m is off the road (0..{road.length_m} m)")
    ix = m.sv.intention_x_m
    if ix is not None and not road.ramp_start_m <= ix < road.ramp_end_m:
        problems.append(f"sv.intention_x_m: {ix} m is off the ramp ({road.ramp_start_m}..{road.ramp_end_m} m)")
    sv_specs = [v for v in vs if v.role == "sv"]
    if ix is not None and sv_specs and sv_specs[0].x_m + 0.5 * sv_specs[0].length_m > ix:
        problems.append(f"sv.intention_x_m: {ix} m lies behind the SV's start front; the intention would form at t = 0")
    roles = [v.role for v in vs]
    for role in ("sv", "hv"):
        if roles.count(role) != 1:
            problems.append(f"vehicles: need exactly one vehicle of role {role!r}, got {roles.count(role)}")
    for i in range(len(vs)):
        for j in range(i + 1, len(vs)):
            a, b = vs[i], vs[j]
            if a.lane == b.lane and abs(a.x_m - b.x_m) < 0.5 * (a.length_m + b.length_m):
                problems.append(
                    f"vehicles[{j}].x_m: {b.vid} overlaps {a.vid} in lane {a.lane} "
                    f"(centres {abs(a.x_m - b.x_m):.2f} m apart, bodies need {0.5 * (a.length_m + b.length_m):.2f} m)"
                )
    return problems


def parse_scenario(data: Mapping[str, object], source: str = "<dict>") -> Scenario:
    """Validate a scenario given as a parsed mapping and build the frozen record."""
    try:
        m = _ScenarioModel.model_validate(data)
    except ValidationError as err:
        raise ScenarioError(format_validation_error(err, "scenario", source)) from None
    problems = _check_vehicles(m)
    if problems:
        raise ScenarioError(f"invalid scenario {source}:\n  " + "\n  ".join(problems))
    road = Road(**m.road.model_dump())
    sim = SimParams(
        road=road,
        av_limits=VehicleLimits(**m.limits.av.model_dump()),
        hv_limits=VehicleLimits(**m.limits.hv.model_dump()),
        av_idm=IdmParams(**m.idm.av.model_dump()),
    )
    return Scenario(
        name=m.name,
        description=m.description,
        sim=sim,
        rates=Rates(**m.rates.model_dump()),
        timeout_s=m.trial.timeout_s,
        settle_after_merge_s=m.trial.settle_after_merge_s,
        perception_range_m=m.sv.perception_range_m,
        controller=m.sv.controller,
        sv_lane_change_duration_s=m.sv.lane_change_duration_s,
        vehicles=tuple(VehicleSpec(**v.model_dump()) for v in m.vehicles),
        position_jitter_m=m.randomise.position_jitter_m,
        speed_jitter_mps=m.randomise.speed_jitter_mps,
        intention_x_m=m.sv.intention_x_m,
    )


def parse_scenario_text(text: str, source: str = "<text>") -> Scenario:
    """Parse and validate scenario TOML text."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(f"invalid scenario {source}: not valid TOML: {err}") from None
    return parse_scenario(data, source)


def load_scenario(path: str | Path | None = None) -> Scenario:
    """Read, parse and validate a scenario file (the shipped default when ``path`` is None)."""
    p = Path(path) if path is not None else DEFAULT_SCENARIO_PATH
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as err:
        raise ScenarioError(f"cannot read scenario {p}: {err.strerror}") from None
    return parse_scenario_text(text, str(p))


def _vehicle_from_spec(s: VehicleSpec, x_m: float, speed_mps: float, road: Road) -> Vehicle:
    return Vehicle(
        s.vid,
        s.role,
        x_m,
        road.lane_center_y_m(s.lane),
        speed_mps,
        0.0,
        0.0,
        0.0,
        s.lane,
        s.lane,
        0,
        s.length_m,
        s.width_m,
        None,
    )


def initial_world(scenario: Scenario, rng: np.random.Generator | None = None) -> World:
    """The world at t = 0. With ``rng``, start positions and speeds are jittered.

    Jitter is uniform within the scenario's bounds. Draws that would make
    two vehicles in one lane closer than body length plus 2 m are redrawn
    (at most 100 times; the unjittered start is valid, so this ends).
    """
    road = scenario.road
    specs = scenario.vehicles
    if rng is None:
        xs = [s.x_m for s in specs]
        vs = [s.speed_mps for s in specs]
    else:
        for _ in range(100):
            xs = [s.x_m + rng.uniform(-scenario.position_jitter_m, scenario.position_jitter_m) for s in specs]
            vs = [
                max(0.0, s.speed_mps + rng.uniform(-scenario.speed_jitter_mps, scenario.speed_jitter_mps))
                for s in specs
            ]
            if _spaced(specs, xs, road):
                break
        else:  # pragma: no cover - needs a pathological scenario
            xs = [s.x_m for s in specs]
            vs = [s.speed_mps for s in specs]
    vehicles = tuple(_vehicle_from_spec(s, x, v, road) for s, x, v in zip(specs, xs, vs, strict=True))
    return World(0.0, 0, vehicles, scenario.sim, ())


def _spaced(specs: tuple[VehicleSpec, ...], xs: list[float], road: Road) -> bool:
    for i in range(len(specs)):
        a = specs[i]
        if a.lane == RAMP_LANE and not road.ramp_start_m <= xs[i] + 0.5 * a.length_m < road.ramp_end_m:
            return False
        for j in range(i + 1, len(specs)):
            b = specs[j]
            if a.lane == b.lane and abs(xs[i] - xs[j]) < 0.5 * (a.length_m + b.length_m) + 2.0:
                return False
    return True
