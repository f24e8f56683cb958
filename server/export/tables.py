"""The table registry: every export table with its columns (name, unit, meaning, type), query and row builder."""

from __future__ import annotations

import ast
import inspect
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from server.export.cells import Column
from server.export.queries import (
    AnySelect,
    _decision_values_q,
    _decision_values_rows,
    _decisions_q,
    _decisions_rows,
    _events_q,
    _inputs_q,
    _inputs_rows,
    _Lookups,
    _responses_q,
    _responses_rows,
    _samples_q,
    _sessions_q,
    _sessions_rows,
    _timing_q,
    _trials_q,
    _trials_rows,
)
from server.trial_metrics import METRIC_FIELDS
from tgld.metrics import TrialMetrics

RowFn = Callable[[Any, _Lookups], Iterable[tuple[Any, ...]]]


@dataclass(frozen=True, slots=True)
class Table:
    """One export table."""

    name: str
    description: str
    columns: tuple[Column, ...]
    query: Callable[[], AnySelect]
    rows: RowFn | None = None
    """Turns one result row into output rows (default: the row itself)."""
    keyed: bool = False
    """The query selects the trial id and the table's own columns only: the six ``_TRIAL_KEY`` columns come
    from one lookup of the trials (a join per sample row would cost more than the rest of the export)."""


def _field_docs(cls: type) -> dict[str, str]:
    """The attribute docstrings of a dataclass (the string under each field), by field name."""
    tree = ast.parse(inspect.getsource(cls))
    body = tree.body[0].body  # type: ignore[attr-defined]
    out: dict[str, str] = {}
    for a, b in zip(body, body[1:], strict=False):
        if (
            isinstance(a, ast.AnnAssign)
            and isinstance(a.target, ast.Name)
            and isinstance(b, ast.Expr)
            and isinstance(b.value, ast.Constant)
            and isinstance(b.value.value, str)
        ):
            out[a.target.id] = " ".join(b.value.value.split())
    return out


def _metric_columns() -> tuple[Column, ...]:
    docs = _field_docs(TrialMetrics)
    kinds = {f: TrialMetrics.__dataclass_fields__[f].type for f in METRIC_FIELDS}
    types = {"float": "float", "bool": "bool", "str": "string", "int": "int"}
    return tuple(
        Column(
            f,
            f"{docs.get(f, f)} (tgld.metrics, computed from the stored samples and events)",
            types.get(str(kinds[f]), "float"),
        )
        for f in METRIC_FIELDS
    )


_KEY = (
    Column("study", "study name"),
    Column("participant", "participant code given by the lab"),
    Column("session_id", "session id", "int"),
)
_TRIAL_KEY = (
    *_KEY,
    Column("trial_id", "trial id (UUID hex)"),
    Column("trial_index", "position of the drive among the session's drives, practice included (0-based)", "int"),
    Column("condition", "condition of the trial (SV controller: tgld, baseline, gap_acceptance)"),
)


_STYLE_SCORE = Column(
    "style_score",
    "normalised score [0, 1] of the session's aggressive-driving scale "
    "(the protocol's style instrument); empty before it is answered",
    "float",
)
_CONDITION_ORDER = Column(
    "condition_order",
    "block order as a code: the letters A, B, ... name the protocol's "
    "block conditions in the protocol's order (AB: the first condition "
    "first); counterbalanced on participant_index",
)

TRIAL_COLUMNS: tuple[Column, ...] = (
    Column("trial_id", "trial id (UUID hex)"),
    Column("participant", "participant code given by the lab"),
    Column("trial", "index of the trial within its controller block, from 0 (empty for practice)", "int"),
    Column("controller", "SV controller (tgld, baseline, gap_acceptance, ...)"),
    Column("seed", "seed of the trial's random generator (a string: 63-bit seeds do not fit a double)"),
    Column("style", "D, N or A: the style of the gamma the drive used (defensive, normal, aggressive)"),
    Column("gamma", "HV style factor given to the controller and the trust model [-] (paper eq. 4)", "float"),
    _STYLE_SCORE,
    Column(
        "trust_score",
        "normalised Jian trust score [0, 1] of the questionnaire rating this trial; empty when none",
        "float",
    ),
    Column("trust_group", "H or L: trust_score >= the protocol's trust.threshold_normalised; empty when unrated"),
    Column("group", "{style}-{trust_group}, e.g. D-H; empty when either is empty"),
    *_metric_columns(),
    Column("end_reason", "library end reason (merged, timeout, collision) or why it was interrupted"),
    Column(
        "final_p_j",
        "p_j of the last SV decision at or before the merge (else before the end) [-] "
        "(the calibrated p_j the controller used, paper eq. 1)",
        "float",
    ),
    Column(
        "final_p_j_raw",
        "raw p_j of that decision: the estimator's evidence before the calibration and the prior, since round 6 "
        "(m + lambda u) / (1 + lambda) of the two columns below (docs/trust.md, Round 6; rounds 4-5 the mean m of "
        "paper eq. 15 over the interaction, before round 4 the running mean with its prior) [-]; empty when the "
        "controller does not record it",
        "float",
    ),
    Column(
        "final_trust_evidence_mean",
        "m, the part of final_p_j_raw from paper eq. 15: its mean over the interaction so far [-] (0.5 before any "
        "interaction update); final_p_j_raw = (m + lambda u) / (1 + lambda) with the estimator's steadiness weight "
        "lambda (docs/trust.md, Round 6); empty when not recorded (a constant trust model, or data from before)",
        "float",
    ),
    Column(
        "final_trust_steadiness",
        "u, the other part of final_p_j_raw: the steadiness W0 / (W0 + W) of the HV's acceleration noise variance W "
        "[-] (0.5 before any interaction update); empty when not recorded",
        "float",
    ),
    Column(
        "final_trust_updates",
        "n, the trust estimator's interaction updates behind final_trust_evidence_mean (the evidence's weight "
        "against the prior's n0); empty when not recorded",
        "int",
    ),
    Column("metrics_computed", "1 when the tgld.metrics columns were computed for this trial", "bool"),
    Column("study", "study name"),
    Column("session_id", "session id", "int"),
    Column("participant_index", "0-based position of the session in its study (creation order)", "int"),
    Column("demo", "1 for a demo or test study", "bool"),
    Column("condition", "condition of the drive's protocol step (the SV controller it names)"),
    _CONDITION_ORDER,
    Column("kind", "practice or trial"),
    Column("block", "1-based block (trials only)", "int"),
    Column("trial_in_block", "1-based trial number within the block", "int"),
    Column("attempt", "1-based attempt at this step (an interrupted drive may be repeated)", "int"),
    Column("status", "running, paused, interrupted, completed, timeout or collision"),
    Column("step_index", "protocol step of the drive", "int"),
    Column("step_key", "stable name of the step (practice:1, trial:b1:t2, ...)"),
    Column("trial_index", "position of the drive among the session's drives, practice included (0-based)", "int"),
    Column("gamma_source", "where gamma came from: default, scale or practice"),
    Column("style_label", "style label of gamma: defensive, normal or aggressive"),
    Column("trust_model", "online trust estimator (mc_lstm or constant)"),
    Column("started_at", "start, ISO 8601 UTC", "timestamp"),
    Column("ended_at", "end of the drive (before the pull-over), ISO 8601 UTC", "timestamp"),
    Column("sim_hz", "simulation rate [Hz]", "float"),
    Column("ticks", "simulation ticks run, pull-over included", "int"),
    Column("missed_deadlines", "tick deadlines dropped by the catch-up policy", "int"),
)
"""Columns of ``trials``: simulate's names first, then the live study's own."""

_DECISION_KEY = (
    *_TRIAL_KEY,
    Column("decision_id", "decision id (a string: a 64-bit key)"),
    Column("tick", "simulation tick of the decision", "int"),
)

TABLES: dict[str, Table] = {
    t.name: t
    for t in (
        Table(
            "sessions",
            "one row per session",
            (
                *_KEY,
                Column(
                    "participant_index",
                    "0-based position of the session in its study (creation order); the AB/BA order alternates on it",
                    "int",
                ),
                Column("demo", "1 for a demo or test study", "bool"),
                Column("protocol_id", "id of the protocol snapshot the session follows"),
                Column("protocol_version", "version of that protocol", "int"),
                Column(
                    "phase", "where the session is: questionnaire, ready, driving, paused, pull_over, trial_end, done"
                ),
                Column("current_step", "index of the current protocol step", "int"),
                Column("gamma", "HV driving-style factor in use for the next drives [-] (paper eq. 4)", "float"),
                Column("gamma_scale", "gamma from the aggressive-driving scale [-]", "float"),
                Column("gamma_refined", "gamma the style classifier read from the practice drive [-]", "float"),
                Column("gamma_source", "where gamma comes from: default, scale or practice"),
                Column("style", "D, N or A: the style of gamma"),
                Column("style_label", "style label of gamma: defensive, normal or aggressive"),
                _STYLE_SCORE,
                _CONDITION_ORDER,
                Column("conditions", "the blocks' conditions in order, separated by |"),
                Column("created_at", "creation time, ISO 8601 UTC", "timestamp"),
                Column("updated_at", "last change, ISO 8601 UTC", "timestamp"),
            ),
            _sessions_q,
            _sessions_rows,
        ),
        Table(
            "trials",
            "one row per drive (practice and trials; an interrupted drive and its repeat are two rows)",
            TRIAL_COLUMNS,
            _trials_q,
            _trials_rows,
        ),
        Table(
            "samples",
            "one row per vehicle per tick",
            (
                *_TRIAL_KEY,
                Column("tick", "simulation tick", "int"),
                Column("t_s", "simulation time [s]", "float"),
                Column("vid", "vehicle id"),
                Column("role", "sv, hv, av or lv"),
                Column("x_m", "longitudinal position of the centre [m]", "float"),
                Column("y_m", "lateral position of the centre, positive to the left [m]", "float"),
                Column("speed_mps", "speed [m/s]", "float"),
                Column("accel_mps2", "longitudinal acceleration [m/s^2]", "float"),
                Column("jerk_mps3", "longitudinal jerk [m/s^3]", "float"),
                Column("heading_rad", "heading relative to the road [rad]", "float"),
                Column("lane", "lane (0 ramp, 1 right, 2 left)", "int"),
                Column("target_lane", "lane being driven to", "int"),
                Column("blinker", "-1 right, 0 off, +1 left", "int"),
            ),
            _samples_q,
            keyed=True,
        ),
        Table(
            "decisions",
            "one row per SV decision",
            (
                *_DECISION_KEY,
                Column("t_s", "simulation time of the decision [s]", "float"),
                Column("controller", "SV controller"),
                Column("p_j", "trust estimate used [-] (paper eq. 1)", "float"),
                Column("gamma", "HV style factor used [-]", "float"),
                Column(
                    "chosen_action",
                    "kind of the action executed: game (an option of the game: see the next two "
                    "columns), or follow, approach, wait, merge, changing, abort",
                ),
                Column("chosen_option_accel_mps2", "acceleration of the chosen game option [m/s^2]", "float"),
                Column("chosen_option_lane", "lane choice of the chosen game option: keep or left"),
                Column("chosen_gap", "gap aimed for (leader|follower)"),
                Column("accel_mps2", "SV acceleration commanded [m/s^2]", "float"),
                Column("lane_change", "1 when this decision starts the lane change", "int"),
                Column("blinker", "SV blinker after the decision", "int"),
                Column("override", "why the safety layer overrode the game (empty when it did not)"),
            ),
            _decisions_q,
            _decisions_rows,
            keyed=True,
        ),
        Table(
            "decision_values",
            "one row per quantity of a decision (long format; join decisions on decision_id)",
            (
                *_DECISION_KEY,
                Column(
                    "candidate_action", "kind of the evaluated option (game, ...); empty for decision-level quantities"
                ),
                Column("candidate_option_accel_mps2", "acceleration of the evaluated game option [m/s^2]", "float"),
                Column("candidate_option_lane", "lane choice of the evaluated game option: keep or left"),
                Column("candidate_gap", "gap of the evaluated option"),
                Column(
                    "quantity",
                    "name of the quantity (p_fv: the predicted probability of the FV response in response_accel_mps2)",
                ),
                Column(
                    "response_accel_mps2",
                    "the FV response a response-distribution quantity is about [m/s^2]; empty for other quantities",
                    "float",
                ),
                Column("value", "value of the quantity", "float"),
            ),
            _decision_values_q,
            _decision_values_rows,
            keyed=True,
        ),
        Table(
            "events",
            "one row per trial event",
            (
                *_TRIAL_KEY,
                Column("tick", "simulation tick", "int"),
                Column("t_s", "simulation time [s]", "float"),
                Column(
                    "kind",
                    "start, blinker_on, lane_change_start, lane_change_abort, merge_done, collision, end, "
                    "pull_over, stopped, pause, resume, deadman_release, interrupt",
                ),
                Column("vid", "vehicle concerned (empty when none)"),
                Column("detail", "free text"),
                Column("unix_ms", "wall-clock time when recorded [ms since 1970-01-01 UTC]", "float"),
            ),
            _events_q,
            keyed=True,
        ),
        Table(
            "inputs",
            "one row per input message from the participant's browser",
            (
                *_KEY,
                Column("trial_id", "trial running when it arrived (empty between trials)"),
                Column("connection_id", "the page load that sent it (empty for rows stored before migration 0006)"),
                Column("seq", "the page's sequence number, unique within connection_id", "int"),
                Column("client_ts_ms", "the page's timestamp [ms since 1970-01-01 UTC, browser clock]", "float"),
                Column("recv_unix_ms", "server receive time [ms since 1970-01-01 UTC]", "float"),
                Column(
                    "applied_tick", "first simulation tick that applied it (empty when no trial was stepping)", "int"
                ),
                Column("applied_unix_ms", "wall-clock start of that tick [ms since 1970-01-01 UTC]", "float"),
                Column("held", "key codes held, space separated"),
                Column("throttle", "analog throttle [0..1], empty for keyboard", "float"),
                Column("brake", "analog brake [0..1], empty for keyboard", "float"),
                Column("key_to_state_ms", "applied_unix_ms - client_ts_ms [ms] (clock offset included)", "float"),
            ),
            _inputs_q,
            _inputs_rows,
        ),
        Table(
            "tick_timing",
            "one row per tick: how late it ran",
            (
                *_TRIAL_KEY,
                Column("tick", "simulation tick", "int"),
                Column("lateness_ms", "start minus deadline [ms]", "float"),
                Column("work_ms", "time spent in the tick [ms]", "float"),
                Column("missed_deadlines", "deadlines dropped just before this tick", "int"),
            ),
            _timing_q,
            keyed=True,
        ),
        Table(
            "responses",
            "one row per questionnaire answer or score",
            (
                *_KEY,
                Column("trial_id", "trial the questionnaire follows (empty when none)"),
                Column("step_index", "protocol step", "int"),
                Column("instrument", "instrument id"),
                Column("submitted_at", "submission time, ISO 8601 UTC", "timestamp"),
                Column("kind", "answer or score"),
                Column(
                    "name", "item id, or score name: total, normalised, n_items, subscale:ID, subscale_normalised:ID"
                ),
                Column("value", "answer or score value (text: answers may be text)"),
            ),
            _responses_q,
            _responses_rows,
        ),
    )
}
