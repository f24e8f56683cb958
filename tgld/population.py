"""Populations of synthetic drivers as data: load, validate, and hand out frozen parameters.

A population file (``data/populations/NAME.toml``) says how a synthetic
driver's latent trust tau and style gamma turn into behaviour: the delay
and decisiveness of the response to the SV's blinker, hesitation, noise,
whether trust changes the willingness to yield, and the jerk of the
driver's foot. ``docs/drivers.md`` gives the source of each effect size.

pydantic validates the file on load (unknown keys, non-finite numbers,
out-of-range values); every problem raises ``PopulationError`` naming the
field. The validated file becomes a frozen dataclass, so the rest of
``tgld`` never sees pydantic.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from tgld.errors import ParameterError
from tgld.validation import format_validation_error

POPULATIONS_DIR = Path(__file__).resolve().parent.parent / "data" / "populations"
"""Where the shipped populations live."""

DEFAULT_POPULATION = "decisive"
"""The population used when none is named (docs/drivers.md says why)."""

_STRICT = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


class PopulationError(ParameterError):
    """A population file that cannot be read or is invalid."""


class _ReactionModel(BaseModel):
    model_config = _STRICT
    notice_range_m: float = Field(gt=0.0, le=300.0)
    base_s: float = Field(ge=0.2, le=3.0)
    distrust_s: float = Field(ge=0.0, le=5.0)
    log_sd: float = Field(ge=0.0, le=1.0)


class _CommitmentModel(BaseModel):
    model_config = _STRICT
    decisiveness_base: float = Field(ge=0.0, le=1.0)
    decisiveness_trust: float = Field(ge=0.0, le=1.0)
    hesitation_rate_per_s: float = Field(ge=0.0, le=5.0)
    max_response_s: float = Field(gt=0.0, le=60.0)


class _NoiseModel(BaseModel):
    model_config = _STRICT
    base_mps2: float = Field(ge=0.0, le=2.0)
    distrust_mps2: float = Field(ge=0.0, le=2.0)
    correlation_s: float = Field(gt=0.0, le=10.0)


class _YieldingModel(BaseModel):
    model_config = _STRICT
    margin_per_gamma_m: float = Field(ge=-100.0, le=100.0)
    trust_shift_m: float = Field(ge=-50.0, le=50.0)
    spread_m: float = Field(gt=0.0, le=50.0)


class _KinematicsModel(BaseModel):
    model_config = _STRICT
    actuation_lag_s: float = Field(gt=0.0, le=2.0)
    comfort_jerk_base_mps3: float = Field(gt=0.0, le=10.0)
    comfort_jerk_per_gamma_mps3: float = Field(ge=0.0, le=10.0)
    comfort_jerk_log_sd: float = Field(ge=0.0, le=1.0)
    emergency_jerk_mps3: float = Field(gt=0.0, le=50.0)
    desired_speed_base_mps: float = Field(gt=0.0, le=40.0)
    desired_speed_per_gamma_mps: float = Field(ge=0.0, le=40.0)


class _PopulationModel(BaseModel):
    model_config = _STRICT
    name: str = Field(min_length=1, max_length=64)
    description: str = ""
    reaction: _ReactionModel
    commitment: _CommitmentModel
    noise: _NoiseModel
    yielding: _YieldingModel
    kinematics: _KinematicsModel


@dataclass(frozen=True, slots=True)
class Population:
    """How latent trust and style become behaviour (one population file)."""

    name: str
    """Population name."""
    description: str
    """Free text."""
    notice_range_m: float
    """The blinker is noticed when the SV is within this distance [m]."""
    reaction_base_s: float
    """Median reaction delay of a fully trusting driver after noticing the blinker [s]."""
    reaction_distrust_s: float
    """Extra median delay of a fully distrusting driver (times 1 - tau) [s]."""
    reaction_log_sd: float
    """Standard deviation of the log of the delay's multiplicative jitter [-]."""
    decisiveness_base: float
    """Weight of the chosen response at tau = 0 [-]."""
    decisiveness_trust: float
    """Extra weight per unit tau [-] (base + trust must not exceed 1)."""
    hesitation_rate_per_s: float
    """Hazard of re-deciding the response at tau = 0 (times 1 - tau) [1/s]."""
    max_response_s: float
    """A response is given up this long after it first started [s]."""
    noise_base_mps2: float
    """Stationary std of the acceleration noise at tau = 1 [m/s^2]."""
    noise_distrust_mps2: float
    """Extra noise std at tau = 0 (times 1 - tau) [m/s^2]."""
    noise_correlation_s: float
    """Correlation time of the OU acceleration noise [s]."""
    yield_margin_per_gamma_m: float
    """SV lead the driver wants before yielding, per unit (gamma - 0.5) [m]."""
    yield_trust_shift_m: float
    """Shift of that margin per unit (tau - 0.5) [m]: negative, trust makes the driver yield more
    readily (cooperative); positive, trust makes the driver yield less (exploiting); 0, none."""
    yield_spread_m: float
    """Logistic spread of the yield decision [m]."""
    actuation_lag_s: float
    """Time constant of the foot on the pedal [s]."""
    comfort_jerk_base_mps3: float
    """Jerk bound of normal driving at gamma = 0 [m/s^3]."""
    comfort_jerk_per_gamma_mps3: float
    """Extra jerk bound per unit gamma [m/s^3]."""
    comfort_jerk_log_sd: float
    """Std of the log of a trial's jerk bound around the style median [-]."""
    emergency_jerk_mps3: float
    """Jerk bound when car following asks for harder than comfortable braking [m/s^3]."""
    desired_speed_base_mps: float
    """Desired speed at gamma = 0.5 [m/s]."""
    desired_speed_per_gamma_mps: float
    """Extra desired speed per unit (gamma - 0.5) [m/s]."""


def parse_population(data: dict[str, Any], source: str = "<dict>") -> Population:
    """Validate a population given as a parsed mapping and build the frozen record."""
    try:
        m = _PopulationModel.model_validate(data)
    except ValidationError as err:
        raise PopulationError(format_validation_error(err, "population", source)) from None
    c = m.commitment
    if c.decisiveness_base + c.decisiveness_trust > 1.0 + 1e-12:
        raise PopulationError(
            f"invalid population {source}:\n  commitment.decisiveness_trust: decisiveness_base + "
            f"decisiveness_trust must be <= 1, got {c.decisiveness_base + c.decisiveness_trust!r}"
        )
    r, n, y, k = m.reaction, m.noise, m.yielding, m.kinematics
    return Population(
        name=m.name,
        description=m.description,
        notice_range_m=r.notice_range_m,
        reaction_base_s=r.base_s,
        reaction_distrust_s=r.distrust_s,
        reaction_log_sd=r.log_sd,
        decisiveness_base=c.decisiveness_base,
        decisiveness_trust=c.decisiveness_trust,
        hesitation_rate_per_s=c.hesitation_rate_per_s,
        max_response_s=c.max_response_s,
        noise_base_mps2=n.base_mps2,
        noise_distrust_mps2=n.distrust_mps2,
        noise_correlation_s=n.correlation_s,
        yield_margin_per_gamma_m=y.margin_per_gamma_m,
        yield_trust_shift_m=y.trust_shift_m,
        yield_spread_m=y.spread_m,
        actuation_lag_s=k.actuation_lag_s,
        comfort_jerk_base_mps3=k.comfort_jerk_base_mps3,
        comfort_jerk_per_gamma_mps3=k.comfort_jerk_per_gamma_mps3,
        comfort_jerk_log_sd=k.comfort_jerk_log_sd,
        emergency_jerk_mps3=k.emergency_jerk_mps3,
        desired_speed_base_mps=k.desired_speed_base_mps,
        desired_speed_per_gamma_mps=k.desired_speed_per_gamma_mps,
    )


def parse_population_text(text: str, source: str = "<text>") -> Population:
    """Parse and validate population TOML text."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise PopulationError(f"invalid population {source}: not valid TOML: {err}") from None
    return parse_population(data, source)


def population_names() -> tuple[str, ...]:
    """Names of the shipped populations."""
    return tuple(sorted(p.stem for p in POPULATIONS_DIR.glob("*.toml")))


def load_population(name_or_path: str | Path | None = None) -> Population:
    """A shipped population by name, or a population file by path (the default when None)."""
    if name_or_path is None:
        name_or_path = DEFAULT_POPULATION
    p = Path(name_or_path)
    if p.suffix != ".toml":
        p = POPULATIONS_DIR / f"{name_or_path}.toml"
        if not p.is_file():
            raise PopulationError(
                f"unknown population {name_or_path!r}; choose from {', '.join(population_names())} or give a .toml path"
            )
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as err:
        raise PopulationError(f"cannot read population {p}: {err.strerror}") from None
    return parse_population_text(text, str(p))
