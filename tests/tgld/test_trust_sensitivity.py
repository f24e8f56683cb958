"""Trust steers the merge: a 36-participant study with p_j held at 0.1 and at 0.9 (slow).

Issue 10, "Done means": the gap taken differs in >= 20 % of the TGLD trials, the SV is faster
with high trust (paired Wilcoxon, p < 0.01), and no trial collides. Study seed 7331 is the
evaluation seed of registration 2 (docs/preregistration.md): this test is that registered study
(`docs/scripts/registered_sensitivity.py` reads the same study from `tgld simulate` folders).
The figures are printed for the report whatever they are.
"""

from __future__ import annotations

from multiprocessing import Pool

import numpy as np
import pytest
from scipy.stats import wilcoxon

from tgld.episode import ConstantTrust
from tgld.scenario import load_scenario
from tgld.study import run_study_trial, study_design

PARTICIPANTS = 36
TRIALS_PER_CONDITION = 2
STUDY_SEED = 7331


def _cell(job: tuple[float, int]) -> tuple[str, int, str, float, bool]:
    value, i = job
    cells = list(study_design(PARTICIPANTS, TRIALS_PER_CONDITION, ("tgld",), STUDY_SEED))
    p, c, k, seq, tau = cells[i]
    st = run_study_trial(load_scenario(), p, c, k, seq, tau, trust_model=ConstantTrust(value), sample_every=10_000)
    m = st.result.metrics
    return p.code, k, m.gap_taken, m.avg_speed_sv_mps, m.collision


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    reason="issue 10 target not met (2026-12-16, issue-11 drivers, seed 0): gap differs in 2.8 % of 72 "
    "trials, SV speed 12.28 vs 12.20 m/s (mean diff +0.02), one-sided p = 0.90, 0 collisions. Cause "
    "(measured): the shared safety layer's trust-independent critical-gap check decides the gap; at the "
    "one decision per trial where it admits the HV's gap, the game merges at p_j 0.1 and 0.9 alike; "
    "feasibility is the same at both. docs/controller.md 'What decides the gap'. Strict: remove this "
    "marker once the test passes.",
)
def test_trust_held_low_or_high_changes_the_merge():
    n = PARTICIPANTS * TRIALS_PER_CONDITION
    with Pool(2) as pool:
        lo = pool.map(_cell, [(0.1, i) for i in range(n)], chunksize=4)
        hi = pool.map(_cell, [(0.9, i) for i in range(n)], chunksize=4)
    assert [r[:2] for r in lo] == [r[:2] for r in hi]
    gap_differs = float(np.mean([a[2] != b[2] for a, b in zip(lo, hi, strict=True)]))
    speed_lo = np.array([r[3] for r in lo])
    speed_hi = np.array([r[3] for r in hi])
    p = float(wilcoxon(speed_hi, speed_lo, alternative="greater").pvalue)
    collisions = sum(r[4] for r in lo) + sum(r[4] for r in hi)
    print(
        f"sensitivity: gap differs in {100 * gap_differs:.1f} % of {n} trials, SV speed median "
        f"{np.median(speed_lo):.2f} (p_j 0.1) vs {np.median(speed_hi):.2f} m/s (0.9), mean diff "
        f"{np.mean(speed_hi - speed_lo):+.3f}, paired Wilcoxon p = {p:.3g}, collisions {collisions}"
    )
    assert collisions == 0
    assert gap_differs >= 0.20
    assert p < 0.01
