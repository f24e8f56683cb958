"""``tgld simulate``: the whole study, headless, with synthetic drivers.

Runs ``tgld.study`` (the same ``advance`` the live server runs) and writes
``trials.csv``, ``samples.csv``, ``decisions.csv``, ``events.csv``,
``summary.json`` and ``figures/*.png`` to ``--out``. The same seed gives the
same files, byte for byte: trials are seeded from (seed, participant, trial)
only, results are written in design order whatever ``--jobs`` is, and floats
are written with ``repr``.
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import math
import sys
import time
from collections.abc import Mapping
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from questionnaires.instrument import Instrument, load_instrument
from questionnaires.protocol import Protocol, load_protocol, style_from_scale, trust_group
from questionnaires.scoring import score
from server.analysis_source import csv_cell
from tgld.analysis import METRICS
from tgld.controllers import DECISION_COLUMNS
from tgld.controllers.tgld import TgldParams
from tgld.controllers.tgld_options import parse_tgld_options, tgld_params_with
from tgld.episode import SAMPLE_COLUMNS
from tgld.errors import ParameterError
from tgld.metrics import TrialMetrics
from tgld.population import DEFAULT_POPULATION, Population, PopulationError, load_population, population_names
from tgld.responses import LikertSpec, likert_answers
from tgld.scenario import CONTROLLERS, Scenario, load_scenario
from tgld.study import StudyTrial, SyntheticParticipant, child_seed, run_study_trial, study_design
from tgld.trust import TRUST_MODELS, make_trust_model

SYNTHETIC_PROTOCOL_PATH = Path(__file__).resolve().parents[3] / "data" / "protocols" / "synthetic_two_styles.yaml"
"""The headless study's protocol: the default one with the paper's two styles (one cut point)."""

NAME = "simulate"
HELP = "Run the study headless with synthetic drivers and write CSV, JSON and figures."
logger = logging.getLogger(__name__)

TRIAL_COLUMNS = (
    "trial_id",
    "participant",
    "participant_index",
    "style",
    "gamma",
    "style_score",
    "trust_latent",
    "trust_score",
    "trust_group",
    "group",
    "controller",
    "trial",
    "seed",
    "end_reason",
    "final_p_j",
    "final_p_j_raw",
    "final_trust_evidence_mean",
    "final_trust_steadiness",
    "final_trust_updates",
    "ticks",
    *TrialMetrics.__dataclass_fields__.keys(),
)


def register(parser: argparse.ArgumentParser) -> None:
    """Options of ``tgld simulate``."""
    parser.add_argument("--participants", type=int, default=8, help="number of synthetic participants (default 8)")
    parser.add_argument(
        "--trials-per-condition", type=int, default=2, help="trials per controller per participant (default 2)"
    )
    parser.add_argument("--seed", type=int, default=0, help="study seed (default 0)")
    parser.add_argument("--out", type=Path, required=True, help="output directory (created)")
    parser.add_argument(
        "--controllers",
        default=None,
        help=f"comma-separated SV controllers from {', '.join(CONTROLLERS)} (default: tgld,baseline)",
    )
    parser.add_argument(
        "--scenario", type=Path, default=None, help="scenario TOML (default: the shipped on-ramp merge)"
    )
    parser.add_argument(
        "--sample-every",
        type=int,
        default=6,
        help="write every Nth tick to samples.csv (default 6 = 10 Hz at 60 Hz; metrics always use every tick)",
    )
    parser.add_argument(
        "--trust",
        choices=TRUST_MODELS,
        default="mc_lstm",
        help="online trust estimator: mc_lstm (the paper's, shipped weights and calibration) or constant "
        "(p_j held at --trust-value)",
    )
    parser.add_argument(
        "--trust-value",
        type=float,
        default=0.5,
        help="p_j of --trust constant, in [0, 1] (default 0.5), for sensitivity studies",
    )
    parser.add_argument(
        "--decision-detail",
        choices=("chosen", "all"),
        default="chosen",
        help="decisions.csv rows: the decision-level quantities plus the chosen candidate's (default), "
        "or every candidate's (about 30,000 rows per TGLD trial)",
    )
    parser.add_argument(
        "--population",
        default=DEFAULT_POPULATION,
        help=f"synthetic drivers: {', '.join(population_names())} or a population .toml (default {DEFAULT_POPULATION})",
    )
    parser.add_argument(
        "--protocol",
        type=Path,
        default=SYNTHETIC_PROTOCOL_PATH,
        help="protocol whose trust threshold and style cut points make the groups from the synthetic "
        "questionnaires (default: data/protocols/synthetic_two_styles.yaml, the paper's two styles)",
    )
    parser.add_argument(
        "--tgld-option",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="a TGLD model option (a scalar field of TgldParams, e.g. coalition_value=hv_disagreement), for "
        "the TGLD arms; repeatable; recorded in summary.json (docs/controller.md, 'Round 6')",
    )
    parser.add_argument("--jobs", type=int, default=1, help="worker processes (default 1; output is the same)")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")


@dataclass(frozen=True, slots=True)
class _Cell:
    """One trial of the study as a worker runs it (picklable)."""

    scenario: Scenario
    participant: SyntheticParticipant
    controller: str
    trial: int
    seq: np.random.SeedSequence
    trust: float
    sample_every: int
    trust_name: str
    population: Population
    trust_value: float
    tgld_params: TgldParams | None


def _run_cell(cell: _Cell) -> StudyTrial:
    # The estimator knows the HV's style gamma, as the controller does (paper Sec. II-B).
    tm = make_trust_model(cell.trust_name, cell.participant.gamma, value=cell.trust_value)
    return run_study_trial(
        cell.scenario,
        cell.participant,
        cell.controller,
        cell.trial,
        cell.seq,
        cell.trust,
        trust_model=tm,
        sample_every=cell.sample_every,
        population=cell.population,
        tgld_params=cell.tgld_params,
    )


def _likert_specs(instrument: Instrument) -> list[LikertSpec]:
    assert instrument.scale is not None
    return [LikertSpec(i.id, i.reverse, instrument.scale.points, instrument.scale.min) for i in instrument.likert_items]


_STYLE_CODES = {"defensive": "D", "normal": "N", "aggressive": "A"}


def questionnaire_scores(
    protocol: Protocol, participant_index: int, gamma: float, trust: float, seed: int, seq: np.random.SeedSequence
) -> dict[str, object]:
    """The synthetic participant's scores, scored by the live study's code (questionnaires.scoring).

    Answers come from ``tgld.responses`` (latent value plus noise): the aggressive-driving scale
    once per participant (latent = gamma; its stream depends on the study seed and the participant
    only, so every trial of a participant sees the same answers), the trust checklist after every
    trial (latent = the trial's tau; stream child 5 of the trial seed, shared by the controllers of
    a paired trial, as one questionnaire per trial cell).
    """
    style_inst = load_instrument(protocol.style.instrument)
    trust_inst = load_instrument(protocol.trust.instrument)
    style_rng = np.random.default_rng(np.random.SeedSequence([seed, 104_729, participant_index]))
    style_score = score(style_inst, likert_answers(gamma, _likert_specs(style_inst), style_rng)).normalised
    trust_rng = np.random.default_rng(child_seed(seq, 5))
    trust_score = score(trust_inst, likert_answers(trust, _likert_specs(trust_inst), trust_rng)).normalised
    style = _STYLE_CODES[style_from_scale(protocol, style_score)]
    tg = "H" if trust_group(protocol, trust_score) == "high" else "L"
    return {
        "style": style,
        "style_score": style_score,
        "trust_score": trust_score,
        "trust_group": tg,
        "group": f"{style}-{tg}",
    }


def simulate(
    scenario: Scenario,
    *,
    out: Path,
    participants: int,
    trials_per_condition: int,
    controllers: tuple[str, ...],
    seed: int,
    sample_every: int = 6,
    jobs: int = 1,
    progress: bool = True,
    trust: str = "mc_lstm",
    decision_detail: str = "chosen",
    trust_value: float = 0.5,
    population: Population | None = None,
    protocol: Protocol | None = None,
    tgld_options: Mapping[str, str] | None = None,
) -> dict:
    """Run the study and write its files; returns the summary.

    ``tgld_options``: TGLD model options as text (``tgld.controllers.tgld_options``), checked before
    any trial runs and recorded in summary.json; none (the shipped model) by default.
    """
    if participants < 1 or trials_per_condition < 1:
        raise ValueError("--participants and --trials-per-condition must be >= 1")
    if sample_every < 1:
        raise ValueError("--sample-every must be >= 1")
    # A bad TGLD option is refused before anything is written.
    tgld_params = tgld_params_with(tgld_options) if tgld_options else None
    out.mkdir(parents=True, exist_ok=True)
    (out / "figures").mkdir(exist_ok=True)
    make_trust_model(trust, 0.5, value=trust_value)  # fail fast on a bad name, value or weights
    pop = population if population is not None else load_population()
    proto = protocol if protocol is not None else load_protocol(SYNTHETIC_PROTOCOL_PATH)
    cells = [
        _Cell(scenario, p, c, k, seq, tau, sample_every, trust, pop, trust_value, tgld_params)
        for p, c, k, seq, tau in study_design(participants, trials_per_condition, controllers, seed)
    ]
    bar = tqdm(total=len(cells), desc="trials", unit="trial", file=sys.stderr, disable=not progress)
    trial_rows = []
    first_samples: list[dict] = []
    with (
        open(out / "samples.csv", "w", newline="") as f_s,
        open(out / "decisions.csv", "w", newline="") as f_d,
        open(out / "events.csv", "w", newline="") as f_e,
    ):
        ws, wd, we = csv.writer(f_s), csv.writer(f_d), csv.writer(f_e)
        ws.writerow(("trial_id", *SAMPLE_COLUMNS))
        wd.writerow(("trial_id", *DECISION_COLUMNS))
        we.writerow(("trial_id", "t_s", "kind", "vid", "detail"))
        if jobs > 1:
            pool = ProcessPoolExecutor(max_workers=jobs)
            it = pool.map(_run_cell, cells, chunksize=1)
        else:
            pool = None
            it = map(_run_cell, cells)
        try:
            for trial_id, st in enumerate(it):
                res = st.result
                for r in res.samples:
                    ws.writerow((trial_id, *(csv_cell(r[c]) for c in SAMPLE_COLUMNS)))
                for r in res.decisions:
                    if decision_detail == "all" or _is_chosen_row(r):
                        wd.writerow((trial_id, *(csv_cell(r[c]) for c in DECISION_COLUMNS)))
                for e in res.events:
                    we.writerow((trial_id, csv_cell(e.t_s), e.kind, e.vid, e.detail))
                seq = cells[trial_id].seq
                row = {
                    "trial_id": trial_id,
                    "participant": st.participant.code,
                    "participant_index": st.participant.index,
                    "gamma": st.participant.gamma,
                    "trust_latent": st.trust,
                    **questionnaire_scores(proto, st.participant.index, st.participant.gamma, st.trust, seed, seq),
                    "controller": st.controller,
                    "trial": st.trial,
                    "seed": seed,
                    "end_reason": res.end_reason,
                    "final_p_j": res.final_p_j,
                    "final_p_j_raw": res.final_p_j_raw,
                    "final_trust_evidence_mean": res.final_trust_evidence.evidence_mean,
                    "final_trust_steadiness": res.final_trust_evidence.steadiness,
                    "final_trust_updates": res.final_trust_evidence.n_updates
                    if res.final_trust_evidence.recorded
                    else None,
                    "ticks": res.ticks,
                    **res.metrics.as_row(),
                }
                trial_rows.append(row)
                if trial_id == 0:
                    first_samples = res.samples
                bar.update(1)
        finally:
            if pool is not None:
                pool.shutdown()
            bar.close()
    with open(out / "trials.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(TRIAL_COLUMNS)
        for row in trial_rows:
            w.writerow(tuple(csv_cell(row[c]) for c in TRIAL_COLUMNS))
    summary = summarise(trial_rows, scenario=scenario, controllers=controllers, seed=seed)
    summary["trust_model"] = trust
    if trust == "constant":
        summary["trust_value"] = trust_value
    summary["population"] = pop.name
    if tgld_options:
        summary["tgld_options"] = dict(tgld_options)  # as given; absent for the shipped model
    (out / "summary.json").write_text(json.dumps(summary, indent=2, sort_keys=True, allow_nan=False) + "\n")
    from server.cli.sim_figures import write_first_figures
    from server.export import write_simulate_dictionary

    write_first_figures(out / "figures", trial_rows, first_samples)
    write_simulate_dictionary(out)  # dictionary.csv, in the export's format
    return summary


def _is_chosen_row(r: dict) -> bool:
    """A decision-level row, or a row of the candidate that was chosen."""
    return r["candidate_action"] == "" or (
        r["candidate_action"] == r["chosen_action"] and r["candidate_gap"] == r["chosen_gap"]
    )


def _finite_median(values) -> float | None:
    a = np.asarray([v for v in values if math.isfinite(v)], dtype=float)
    return float(np.median(a)) if a.size else None


def summarise(rows: list[dict], *, scenario: Scenario, controllers: tuple[str, ...], seed: int) -> dict:
    """Counts and medians by controller (JSON-safe: no NaN or inf)."""
    by_ctrl = {}
    for c in controllers:
        rs = [r for r in rows if r["controller"] == c]
        by_ctrl[c] = {
            "trials": len(rs),
            "collisions": sum(1 for r in rs if r["collision"]),
            "merged": sum(1 for r in rs if r["merge_completed"]),
            "timeouts": sum(1 for r in rs if r["end_reason"] == "timeout"),
            "median": {k: _finite_median(r[k] for r in rs) for k in (*METRICS, "merge_time_s")},
        }
    return {
        "scenario": scenario.name,
        "seed": seed,
        "trials": len(rows),
        "participants": len({r["participant"] for r in rows}),
        "controllers": by_ctrl,
    }


def run(args: argparse.Namespace) -> int:
    """Entry point of ``tgld simulate``."""
    scenario = load_scenario(args.scenario)
    try:
        population = load_population(args.population)
        protocol = load_protocol(args.protocol)
    except (PopulationError, ValueError) as err:
        print(f"tgld simulate: error: {err}", file=sys.stderr)
        return 2
    names = tuple(n.strip() for n in (args.controllers or "tgld,baseline").split(",") if n.strip())
    for n in names:
        if n not in CONTROLLERS:
            print(
                f"tgld simulate: error: unknown controller {n!r}; choose from {', '.join(CONTROLLERS)}", file=sys.stderr
            )
            return 2
    try:
        tgld_options = parse_tgld_options(args.tgld_option)
    except ParameterError as err:
        print(f"tgld simulate: error: {err}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    try:
        summary = simulate(
            scenario,
            out=args.out,
            participants=args.participants,
            trials_per_condition=args.trials_per_condition,
            controllers=names,
            seed=args.seed,
            sample_every=args.sample_every,
            jobs=args.jobs,
            progress=not args.no_progress,
            trust=args.trust,
            decision_detail=args.decision_detail,
            trust_value=args.trust_value,
            population=population,
            protocol=protocol,
            tgld_options=tgld_options,
        )
    except ValueError as err:
        print(f"tgld simulate: error: {err}", file=sys.stderr)
        return 2
    wall_s = time.perf_counter() - t0
    for c, s in summary["controllers"].items():
        print(
            f"{c}: {s['trials']} trials, {s['merged']} merged, {s['collisions']} collisions, {s['timeouts']} timeouts"
        )
    # The wall time is printed, not written: the folder stays the same byte for byte whatever the
    # machine's load and --jobs (issue 11: 36 participants x 2 conditions x 2 trials in under a minute
    # with --jobs 2, on a quiet machine).
    print(f"simulated {summary['trials']} trials in {wall_s:.1f} s with --jobs {args.jobs} (figures and CSV included)")
    print(f"wrote {args.out}/trials.csv, samples.csv, decisions.csv, events.csv, summary.json, figures/")
    return 0
