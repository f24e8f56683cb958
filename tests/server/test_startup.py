"""Start-up wiring (``server.startup``): rate overrides checked by the scenario's own rule."""

from __future__ import annotations

import pytest

from server.startup import scenario_with_rates
from tgld.errors import ParameterError
from tgld.scenario import load_scenario


def test_rate_overrides_replace_the_scenarios_own() -> None:
    s = scenario_with_rates(load_scenario(), 120.0, None, 20.0)
    assert (s.rates.sim_hz, s.rates.decision_hz, s.rates.trust_hz) == (120.0, load_scenario().rates.decision_hz, 20.0)


@pytest.mark.parametrize(
    ("sim_hz", "decision_hz", "trust_hz"), [(60.0, 7.0, None), (50.0, None, 20.0), (10.0, 20.0, None)]
)
def test_rates_that_do_not_divide_the_sim_rate_are_refused(sim_hz, decision_hz, trust_hz) -> None:
    with pytest.raises(ParameterError, match="whole number of ticks"):
        scenario_with_rates(load_scenario(), sim_hz, decision_hz, trust_hz)
