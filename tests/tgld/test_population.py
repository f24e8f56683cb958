"""Population files: each shipped one loads; a bad one is a clear error naming the field."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from tgld.drivers import make_driver
from tgld.population import (
    DEFAULT_POPULATION,
    POPULATIONS_DIR,
    PopulationError,
    load_population,
    parse_population,
    population_names,
)


def _data(name: str = "decisive") -> dict:
    return tomllib.loads((POPULATIONS_DIR / f"{name}.toml").read_text())


@pytest.mark.parametrize("name", ["decisive", "cooperative", "exploiting"])
def test_each_shipped_population_loads(name):
    pop = load_population(name)
    assert pop.name == name
    assert name in population_names()


def test_default_population_is_shipped():
    assert load_population(None).name == DEFAULT_POPULATION


def test_trust_shifts_yielding_only_where_the_population_says():
    dec, coop, expl = (load_population(n) for n in ("decisive", "cooperative", "exploiting"))
    margin = {
        p.name: (make_driver(0.5, 0.9, p).yield_margin_m - make_driver(0.5, 0.1, p).yield_margin_m)
        for p in (dec, coop, expl)
    }
    assert margin["decisive"] == 0.0
    assert margin["cooperative"] < 0.0 < margin["exploiting"]


def test_unknown_key_is_an_error_naming_it():
    d = _data()
    d["yielding"]["trust_sift_m"] = 1.0
    with pytest.raises(PopulationError, match=r"yielding\.trust_sift_m: unknown key"):
        parse_population(d, "bad.toml")


def test_out_of_range_value_is_an_error_naming_it():
    d = _data()
    d["reaction"]["base_s"] = -1.0
    with pytest.raises(PopulationError, match=r"reaction\.base_s"):
        parse_population(d, "bad.toml")


def test_decisiveness_above_one_is_refused():
    d = _data()
    d["commitment"]["decisiveness_base"] = 0.5
    with pytest.raises(PopulationError, match=r"commitment\.decisiveness_trust"):
        parse_population(d, "bad.toml")


def test_non_finite_and_missing_values_are_refused():
    d = _data()
    d["noise"]["base_mps2"] = float("nan")
    with pytest.raises(PopulationError, match=r"noise\.base_mps2: must be a finite number"):
        parse_population(d, "bad.toml")
    d = _data()
    del d["kinematics"]
    with pytest.raises(PopulationError, match=r"kinematics"):
        parse_population(d, "bad.toml")


def test_unknown_population_name_lists_the_shipped_ones():
    with pytest.raises(PopulationError, match="decisive"):
        load_population("nonesuch")


def test_jerk_bound_is_drawn_per_driver_with_an_rng():
    pop = load_population()
    fixed = make_driver(0.7, 0.5, pop)
    drawn = {make_driver(0.7, 0.5, pop, np.random.default_rng(s)).comfort_jerk_mps3 for s in range(5)}
    assert fixed.comfort_jerk_mps3 == pytest.approx(pop.comfort_jerk_base_mps3 + 0.7 * pop.comfort_jerk_per_gamma_mps3)
    assert len(drawn) == 5


def test_the_flat_noise_robustness_population_is_decisive_without_the_noise_link():
    """docs/robustness/flat_noise.toml (docs/trust.md, "Round 6") differs from ``decisive`` only in the noise."""
    from dataclasses import asdict
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    flat = load_population(root / "docs" / "robustness" / "flat_noise.toml")
    dec = asdict(load_population("decisive"))
    differ = {k for k, v in asdict(flat).items() if v != dec[k]}
    assert differ == {"name", "description", "noise_base_mps2", "noise_distrust_mps2"}
    assert flat.noise_distrust_mps2 == 0.0
    assert make_driver(0.5, 0.05, flat).noise_sigma_mps2 == make_driver(0.5, 0.95, flat).noise_sigma_mps2
