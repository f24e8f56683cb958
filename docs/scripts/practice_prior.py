"""Would a trust prior from a practice drive let dynamic trust reach the gap choice? (a dev measurement)

    python docs/scripts/practice_prior.py [--jobs 2] SEED [SEED ...]

For each study seed, the 36 participants x 1 trial of ``tgld simulate``'s design. Each participant first
drives one practice trial (the ``baseline`` controller, as the live protocol's practice drive, its own
seed; the online estimator in the loop, style known), and its final p_j becomes the prior of the
participant's trial (``OnlineTrustEstimator.with_prior``) instead of the paper's 0.5. The trial is then
driven by four arms on the same seed: ``tgld`` (prior 0.5), ``tgld`` with the practice prior,
``static_trust`` and ``baseline``. Prints how well the prior reads the latent trust, and for each pair
of arms the trials whose gap differs and the SV's speed difference with its one-sided Wilcoxon p.

The measurement behind ``docs/analysis.md``, "Registration 6", "A prior from the practice drive". Use
development seeds only (``docs/preregistration.md`` lists the evaluation seeds); the shipped study does not
use a practice prior.
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np
from scipy.stats import spearmanr, wilcoxon

from tgld.drivers import make_driver
from tgld.scenario import DEFAULT_SCENARIO_PATH, load_scenario
from tgld.study import SyntheticParticipant, child_seed, run_study_trial, run_trial, study_design
from tgld.trust import load_default_estimator

PRACTICE_TAG = 99_999
"""Last entropy word of a practice drive's seed (apart from every trial seed of the design)."""
ARMS = (
    ("tgld", "tgld", False),
    ("tgld_prior", "tgld", True),
    ("static_trust", "static_trust", False),
    ("baseline", "baseline", False),
)
"""(arm name, controller, whether the estimator starts from the practice prior)."""


@dataclass(frozen=True, slots=True)
class ArmResult:
    """What one arm's trial gave."""

    avg_speed_sv_mps: float
    gap_taken: str


@dataclass(frozen=True, slots=True)
class CellResult:
    """One participant's practice prior, latent trust and the arms' trials."""

    prior: float
    tau: float
    arms: dict[str, ArmResult]


def practice_prior(seed: int, p: SyntheticParticipant) -> float:
    """The final p_j of participant ``p``'s practice drive (``baseline`` controller, the online estimator)."""
    seq = np.random.SeedSequence([seed, p.index, PRACTICE_TAG])
    driver = make_driver(p.gamma, p.trust, None, np.random.default_rng(child_seed(seq, 4)))
    est = load_default_estimator(p.gamma)
    return run_trial(
        load_scenario(DEFAULT_SCENARIO_PATH), "baseline", driver, seq, trust_model=est, sample_every=10_000
    ).final_p_j


def run_cell(cell: tuple[int, SyntheticParticipant, int, np.random.SeedSequence, float]) -> CellResult:
    seed, p, k, seq, trust = cell
    import torch

    torch.set_num_threads(1)
    sc = load_scenario(DEFAULT_SCENARIO_PATH)
    prior = practice_prior(seed, p)
    arms = {}
    for name, controller, with_prior in ARMS:
        est = load_default_estimator(p.gamma)
        if with_prior:
            est = est.with_prior(prior)
        r = run_study_trial(sc, p, controller, k, seq, trust, trust_model=est, sample_every=10_000).result
        arms[name] = ArmResult(r.metrics.avg_speed_sv_mps, r.metrics.gap_taken)
    return CellResult(prior, trust, arms)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("seeds", type=int, nargs="+", help="study seeds (development seeds only)")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    args = ap.parse_args()
    cells = [(s, p, k, seq, t) for s in args.seeds for p, _, k, seq, t in study_design(36, 1, ("tgld",), s)]
    with ProcessPoolExecutor(args.jobs) as ex:
        res = list(ex.map(run_cell, cells))
    prior = np.array([r.prior for r in res])
    tau = np.array([r.tau for r in res])
    high = tau >= 0.5
    print(
        f"seeds {args.seeds}, {len(res)} trials: practice prior against latent trust: Spearman rho "
        f"{spearmanr(prior, tau)[0]:+.3f}, mean |prior - tau| {np.abs(prior - tau).mean():.3f}, "
        f"range {prior.min():.2f}-{prior.max():.2f}"
    )
    for a, b in (
        ("tgld_prior", "static_trust"),
        ("tgld", "static_trust"),
        ("tgld_prior", "tgld"),
        ("tgld_prior", "baseline"),
        ("tgld", "baseline"),
    ):
        d = np.array([r.arms[a].avg_speed_sv_mps - r.arms[b].avg_speed_sv_mps for r in res])
        gaps = sum(r.arms[a].gap_taken != r.arms[b].gap_taken for r in res)
        nz = d[np.abs(d) > 1e-9]
        p1 = wilcoxon(nz, alternative="greater").pvalue if nz.size > 5 else float("nan")
        print(
            f"  {a} vs {b}: gap differs in {gaps} of {len(res)}; SV speed difference mean {d.mean():+.3f} m/s "
            f"(high trust {d[high].mean():+.3f}, low {d[~high].mean():+.3f}); faster {int(np.sum(d > 1e-9))}, "
            f"slower {int(np.sum(d < -1e-9))}; one-sided Wilcoxon p {p1:.3g}"
        )


if __name__ == "__main__":
    main()
