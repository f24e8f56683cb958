"""tgld.controllers.tgld_options: TGLD model options as text, checked against TgldParams."""

from __future__ import annotations

import pytest

from tgld.controllers import make_controller
from tgld.controllers.tgld import TgldController, TgldParams
from tgld.controllers.tgld_options import ARM_FIELDS, parse_tgld_options, tgld_params_with
from tgld.errors import ParameterError


def test_each_kind_of_field_is_converted_and_the_rest_stay_the_defaults():
    p = tgld_params_with(
        {"coalition_value": "hv_disagreement", "predicted_lag_check": "false", "horizon_samples": "8", "beta_fv": "0.2"}
    )
    assert (p.coalition_value, p.predicted_lag_check, p.horizon_samples, p.beta_fv) == (
        "hv_disagreement",
        False,
        8,
        0.2,
    )
    assert p.hv_coop_on == TgldParams().hv_coop_on and p.weights == TgldParams().weights


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"coalition_value": "bogus"}, "not one of hv_disagreement, as_printed, as_printed_hv"),
        ({"predicted_lag_check": "maybe"}, "not a boolean"),
        ({"beta_fv": "fast"}, "not a number"),
        ({"beta_fv": "nan"}, "not finite"),
        ({"horizon_samples": "2.5"}, "not a number"),
        ({"weights": "1"}, "not a settable TGLD option"),
        ({"no_such_field": "1"}, "not a settable TGLD option"),
        ({"trust_source": "none"}, "set by the arm"),
    ],
)
def test_bad_options_are_refused_with_what_is_allowed(options, message):
    with pytest.raises(ParameterError, match=message):
        tgld_params_with(options)


def test_the_arms_fields_are_never_settable():
    assert {"name", "trust_source", "trust_reward"} == ARM_FIELDS
    for name in ARM_FIELDS:
        with pytest.raises(ParameterError, match="set by the arm"):
            tgld_params_with({name: "x"})


def test_parsing_name_value_items():
    assert parse_tgld_options(["a=1", " b = x ", "a=2"]) == {"a": "2", "b": "x"}
    for bad in ("a", "=1", "a=", " = "):
        with pytest.raises(ParameterError, match="expected NAME=VALUE"):
            parse_tgld_options([bad])


def test_the_arm_keeps_its_own_trust_fields_with_an_option_set():
    params = tgld_params_with({"coalition_value": "hv_disagreement"})
    for arm in ("tgld", "baseline", "static_trust", "tgld_no_reward"):
        ctrl = make_controller(arm, params)
        assert isinstance(ctrl, TgldController)
        assert ctrl.params.coalition_value == "hv_disagreement" and ctrl.params.name == arm
    assert make_controller("baseline", params).params.trust_source == "none"
