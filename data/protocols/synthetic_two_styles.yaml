# The protocol of the headless study (tgld simulate): the default protocol with the paper's two
# driving styles (Sec. III-A: 18 aggressive, 18 defensive), i.e. the default protocol's documented
# one-cut-point option: one cut point and gammas [0.3, 0.7]. See docs/drivers.md.
id: synthetic_two_styles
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
  # One cut point at the midpoint of the scale (item mean 3.5 on 1..6): the paper's two groups.
  # Between the 16 scores three items can give (k/15), so no score sits on the cut point.
  cut_points_normalised: [0.5]
  gammas: [0.3, 0.7]
  labels: [defensive, aggressive]

interrupted_trial:
  # repeat: run the interrupted trial again, at most max_attempts attempts in all.
  policy: repeat
  max_attempts: 3
