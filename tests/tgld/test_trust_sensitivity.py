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

import pytest

from server.benches.sensitivity import measure
from tgld.sensitivity import markdown_table

PARTICIPANTS = 36
TRIALS_PER_CONDITION = 2
STUDY_SEED = 7919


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
    # The cells of `tgld simulate --controllers tgld --trust constant` (tgld.study), through the
    # bench's runner, so the bench, the docs script and this test share tgld.sensitivity's figures.
    run = measure(PARTICIPANTS, TRIALS_PER_CONDITION, STUDY_SEED, 0.1, 0.9, jobs=2)
    fig = run.figures_
    print(markdown_table(fig, 0.1, 0.9))
    met = fig.targets_met()
    assert met["no collision"], met
    assert met["gap differs"], met
    assert met["SV faster"], met
