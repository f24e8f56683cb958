"""Start-up wiring: the scenario, the study protocol, the loop parameters and the model factories of the settings.

Both the web process (``server.app``) and a session worker process
(``server.workers``) build their ``RuntimeEnv`` here, so neither imports the
other.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt
from pydantic import ValidationError

from server.errors import SettingsError
from server.runtime.params import RuntimeParams, StyleRefiner, TrustFactory
from server.runtime.render_pump import View, ViewFactory
from server.runtime.warm_up import warm_up
from server.settings import Settings
from server.study import StudyProtocol, load_study_protocol
from tgld.errors import ModelWeightsError, ParameterError
from tgld.scenario import Rates, Scenario, _RatesModel, load_scenario

logger = logging.getLogger(__name__)


def scenario_with_rates(
    scenario: Scenario, sim_hz: float | None, decision_hz: float | None, trust_hz: float | None
) -> Scenario:
    """``scenario`` with any given rate replaced (the scenario's own otherwise).

    The rates are checked by the scenario file's own rule (``tgld.scenario``: each rate divides
    ``sim_hz`` into whole ticks); ``ParameterError`` when they do not.
    """
    r = scenario.rates
    rates = Rates(sim_hz or r.sim_hz, decision_hz or r.decision_hz, trust_hz or r.trust_hz)
    try:
        _RatesModel(sim_hz=rates.sim_hz, decision_hz=rates.decision_hz, trust_hz=rates.trust_hz)
    except ValidationError as err:
        reasons = "; ".join(e["msg"] for e in err.errors())
        raise ParameterError(f"rates {rates}: {reasons}") from None
    return replace(scenario, rates=rates)


def load_settings_scenario(settings: Settings) -> Scenario:
    """The scenario of ``settings`` with its rate overrides."""
    scenario = load_scenario(settings.scenario_path)
    return scenario_with_rates(scenario, settings.sim_hz, settings.decision_hz, settings.trust_hz)


def study_conditions(study: StudyProtocol) -> tuple[str, ...]:
    """Every SV controller the protocol uses (practice first), for the warm-up."""
    p = study.protocol
    practice = [pg.condition for pg in p.sequence if pg.kind == "practice"]
    return tuple(dict.fromkeys([*practice, *p.blocks.conditions]))


def runtime_params(settings: Settings, scenario: Scenario) -> RuntimeParams:
    """The ``tgld``-free parameter record of the session loops."""
    render_hz = settings.render_hz or scenario.rates.sim_hz
    return RuntimeParams(
        deadman_timeout_s=settings.deadman_timeout_s,
        max_catchup_ticks=settings.max_catchup_ticks,
        pull_over_decel_mps2=settings.pull_over_decel_mps2,
        render_every_ticks=max(1, round(scenario.rates.sim_hz / render_hz)),
    )


def make_trust_factory(settings: Settings) -> TrustFactory | None:
    """The trust model factory of ``settings``; None means the library's constant p_j = 0.5 (``constant``).

    Missing or bad LSTM weights stop the start-up with ``SettingsError``: a
    study must never run silently on another trust model than it asked for.
    """
    if settings.trust_model == "constant":
        return None
    from tgld.trust import load_predictor, make_trust_model

    try:
        load_predictor()
    except ModelWeightsError as err:
        raise SettingsError(
            f"TGLD_TRUST_MODEL={settings.trust_model}: the trust model cannot load its weights ({err}). "
            "Restore data/models, train them with `tgld train-predictor`, or set TGLD_TRUST_MODEL=constant "
            "to run with p_j = 0.5 on purpose."
        ) from None
    import torch

    # One intra-op thread: the predictor's tensors are tiny, and torch's thread pool fighting the
    # session threads for 2 cores made one trust update take 280 ms instead of 0.2 ms (measured here).
    torch.set_num_threads(1)
    name = settings.trust_model
    return lambda gamma: make_trust_model(name, gamma)


def make_style_refiner(scenario: Scenario) -> StyleRefiner:
    """gamma from a practice drive's trust-feature track, by the shipped classifier (``tgld.style``).

    Missing weights stop the start-up with ``SettingsError``, like the trust model's.
    """
    from tgld.style import load_style_classifier, track_style_features

    try:
        clf = load_style_classifier()
    except ModelWeightsError as err:
        raise SettingsError(f"the driving-style classifier cannot load ({err})") from None
    dt_s = 1.0 / scenario.rates.trust_hz

    def refine(features: npt.NDArray[np.float64]) -> float:
        return float(clf.predict_gamma(track_style_features(features, dt_s))[0])

    return refine


def make_view_factory(port_base: int, mirror_hz: float | None = None) -> ViewFactory | None:
    """A factory of ``web_ui.view.SessionView`` (on 127.0.0.1 only: browsers reach it through the app's
    proxy, ``server.api.view_proxy``), or None when ``web_ui`` has none. ``mirror_hz``: the mirrors'
    drawing rate (None: the view's ``MIRROR_HZ``).

    The n-th view made tries ``port_base + n`` first; a busy port moves on to the next free one inside
    viser, and the view reports the real one.
    """
    try:
        from web_ui.view import MIRROR_HZ, SessionView
    except ImportError as err:
        logger.warning("no driving view available (%s); sessions run headless", err)
        return None
    lock = threading.Lock()
    counter = [0]

    def factory(scenario: Scenario) -> View:
        with lock:
            offset = counter[0]
            counter[0] += 1
        return SessionView(road=scenario.road, port=port_base + offset, mirror_hz=mirror_hz or MIRROR_HZ)

    return factory


@dataclass(frozen=True, slots=True)
class RuntimeEnv:
    """What every session loop of a process shares, built from the settings (the web process or a worker)."""

    settings: Settings
    scenario: Scenario
    study: StudyProtocol
    params: RuntimeParams
    trust_factory: TrustFactory | None
    style_refiner: StyleRefiner | None
    """None in a web process whose sessions run in workers (``runtime_env(models=False)``)."""

    def warm_up(self) -> None:
        """Import and run every controller and the trust model once (``server.runtime.warm_up``)."""
        warm_up(
            self.scenario,
            study_conditions(self.study),
            self.trust_factory,
            ticks=self.scenario.rates.ticks_per_decision + 1,
        )


def runtime_env(settings: Settings, *, models: bool = True) -> RuntimeEnv:
    """Scenario, protocol, loop parameters, trust model and style classifier of ``settings``.

    ``models=False`` leaves the trust model and the style classifier out (None): a web process whose
    session loops all run in worker processes never runs them, and loading them would import torch
    and scipy's optimiser into it for nothing (about 150 MB). The workers load them, and
    ``WorkerPool.start(wait=True)`` reports a worker that cannot as the ``SettingsError`` it is.

    Raises ``SettingsError`` (or the scenario's and protocol's own errors) when any of them cannot load.
    """
    scenario = load_settings_scenario(settings)
    return RuntimeEnv(
        settings=settings,
        scenario=scenario,
        study=load_study_protocol(settings.protocol_path),
        params=runtime_params(settings, scenario),
        trust_factory=make_trust_factory(settings) if models else None,
        style_refiner=make_style_refiner(scenario) if models else None,
    )
