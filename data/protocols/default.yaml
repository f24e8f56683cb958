# The default TGLD study protocol: the session as data (see docs/questionnaires.md).
# Edit this file (or copy it) to change the study; no code changes are needed.
id: default
version: 1
title: TGLD on-ramp merge study (within subjects, TGLD vs. baseline)
description: >-
  Consent, demographics and the aggressive-driving scale, one practice drive, then one
  block of trials per condition in AB/BA order, with the trust checklist after every merge.

sequence:
  - {kind: consent, instrument: consent}
  - {kind: questionnaire, instrument: demographics}
  - {kind: questionnaire, instrument: dbq_aggressive_violations}
  # Practice is for learning the controls (and refining gamma from driving data).
  # It uses the baseline controller so that no participant previews the TGLD
  # condition before their first block; it is not rated.
  - {kind: practice, drives: 1, condition: baseline}
  - {kind: blocks}
  - kind: end
    message: Thank you. The study is complete; you may close this page.

blocks:
  conditions: [tgld, baseline]
  # The paper does not state trials per driver; 3 per condition is a lab choice
  # that keeps a session short while giving more than one rating per condition.
  trials_per_condition: 3
  order:
    # ab_ba: even participant index -> tgld first; odd -> baseline first.
    scheme: ab_ba
  questionnaire_after_trial: jian_trust

trust:
  instrument: jian_trust
  # High trust if the normalised Jian score (mean - 1) / 6 is >= 0.5, i.e. a mean
  # at or above 4, the midpoint of the 1..7 scale. No standard cut-off exists; the
  # midpoint is the only threshold that needs no sample. A median split of the
  # lab's own data is the usual alternative.
  threshold_normalised: 0.5

style:
  instrument: dbq_aggressive_violations
  # gamma (eq. 4): 0.3 defensive, 0.5 normal, 0.7 aggressive, as in the paper.
  # No standard cut-off exists for the DBQ aggressive violations. The default cuts
  # at 0.3 and 0.7 (item means 2.5 and 4.5): near-equal thirds of the range,
  # symmetric about the midpoint, and between the 16 scores three items can give
  # (k/15), so no score sits on a cut point: item sums 3-7 defensive, 8-13 normal,
  # 14-18 aggressive. These scores usually sit low in the range, so most drivers
  # will be classed defensive. Replace the cut points with your pilot sample's
  # tertiles (questionnaires.tertile_cut_points), or use one cut point and gammas
  # [0.3, 0.7] for the paper's two groups.
  cut_points_normalised: [0.3, 0.7]
  gammas: [0.3, 0.5, 0.7]
  labels: [defensive, normal, aggressive]

interrupted_trial:
  # repeat: run the interrupted trial again, at most max_attempts attempts in all.
  policy: repeat
  max_attempts: 3

collided_trial:
  # continue: a drive that ends in a collision counts as driven (status `collision`);
  # the session goes on with its questionnaire, as after any drive. A collision is
  # one of the outcomes the paper reports, so repeating it would hide it. Use
  # repeat (at most max_attempts attempts in all) to run such a drive again.
  policy: continue
  max_attempts: 3
