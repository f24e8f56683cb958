"""Trust steers the merge: a 36-participant study with p_j held at 0.1 and at 0.9 (slow).

Issue 10, "Done means": the gap taken differs in >= 20 % of the TGLD trials, the SV is faster
with high trust (paired Wilcoxon, p < 0.01), and no trial collides. Study seed 7919 is the
evaluation seed of registration 5 (docs/preregistration.md; controller round 6, eq. 1's HV term as
printed and the mixture for every action, on the shipped scenario with the SV starting level with
HV1): this test is that registered study (`docs/scripts/registered_sensitivity.py` reads the same study from
`tgld simulate` folders).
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
STUDY_SEED = 7919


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
    reason="issue 10 targets missed narrowly in registration 5's evaluation (2026-12-25, seed 7919, controller "
    "round 6, docs/analysis.md 'Registration 5'): gap differs in 19.4 % of 72 trials (14; target 20 %), SV speed "
    "13.78 (p_j 0.1) vs 13.98 m/s (0.9), mean diff +0.433, one-sided p = 0.0155 (target 0.01), 0 collisions. "
    "Measured: 11 gaps move from behind AV3 to ahead of the HV at the first decisions (+3.9 m/s each), 3 the other "
    "way (aggressive drivers: at 0.9 the SV waits in the HV's gap for a yield that does not come). "
    "Strict: remove this marker once the test passes.",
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
