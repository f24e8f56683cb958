"""Synthetic questionnaire answers: in range, reverse keyed, and scored near the latent by the live code."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from questionnaires.instrument import load_instrument
from questionnaires.scoring import score
from tgld.responses import LikertSpec, likert_answers

JIAN = load_instrument("jian_trust")
SPECS = [LikertSpec(i.id, i.reverse, JIAN.scale.points, JIAN.scale.min) for i in JIAN.likert_items]


@settings(max_examples=50, deadline=None)
@given(st.floats(0.0, 1.0), st.integers(0, 2**32 - 1))
def test_answers_are_valid_for_the_live_scoring(theta, seed):
    ans = likert_answers(theta, SPECS, np.random.default_rng(seed))
    assert set(ans) == {s.item_id for s in SPECS}
    assert all(1 <= v <= 7 for v in ans.values())
    s = score(JIAN, ans)
    assert 0.0 <= s.normalised <= 1.0


def test_scores_track_the_latent_with_noise():
    rng = np.random.default_rng(0)
    thetas = rng.uniform(0.05, 0.95, 300)
    scores = np.array([score(JIAN, likert_answers(float(t), SPECS, rng)).normalised for t in thetas])
    err = scores - thetas
    assert abs(err.mean()) < 0.03
    assert 0.01 < err.std() < 0.1


def test_reverse_items_are_answered_on_the_mirrored_latent():
    ans = likert_answers(1.0, SPECS, np.random.default_rng(1))
    rev = [ans[s.item_id] for s in SPECS if s.reverse]
    fwd = [ans[s.item_id] for s in SPECS if not s.reverse]
    assert np.mean(rev) < np.mean(fwd)
