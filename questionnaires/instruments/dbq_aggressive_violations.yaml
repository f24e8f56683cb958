# The three aggressive-violation items of the Manchester Driver Behaviour
# Questionnaire (DBQ), used here to classify driving style before the drives.
# Only these three items are shipped because they are the only aggressive-driving
# wording we can attribute exactly; see docs/questionnaires.md.
id: dbq_aggressive_violations
version: 1
title: Your driving
status: published wording
citation: >-
  Lawton, R., Parker, D., Manstead, A. S. R., & Stradling, S. G. (1997). The role of
  affect in predicting social behaviors: The case of road traffic violations. Journal of
  Applied Social Psychology, 27(14), 1258-1276. Item wording and the 1-6 response
  anchors as reproduced in Lajunen, T., Parker, D., & Summala, H. (2004). The Manchester
  Driver Behaviour Questionnaire: A cross-cultural study. Accident Analysis & Prevention,
  36(2), 231-238.
adaptation: >-
  The published stem "How often do you ..." is written into each item so that each item
  reads as a full question. The wording was checked against the reproduction in Lajunen
  et al. (2004), not against the print of Lawton et al. (1997). Some reproductions read
  "a certain type of a driver"; we use "a certain type of driver". The instructions
  are the lab's own.
instructions: >-
  Think about how you usually drive. For each question, choose how often you do this,
  from 1 (never) to 6 (nearly all the time). There are no right or wrong answers.
scale:
  points: 6
  min: 1
  anchors:
    1: never
    2: hardly ever
    3: occasionally
    4: quite often
    5: frequently
    6: nearly all the time
items:
  - id: horn_annoyance
    type: likert
    text: How often do you sound your horn to indicate your annoyance to another road user?
  - id: anger_chase
    type: likert
    text: >-
      How often do you become angered by another driver and give chase with the
      intention of giving him/her a piece of your mind?
  - id: anger_hostility
    type: likert
    text: >-
      How often do you become angered by a certain type of driver and indicate your
      hostility by whatever means you can?
# Total: mean of the 3 items, 1..6 (no item is reversed). Normalised: (mean - 1) / 5.
# The protocol maps the normalised score to the driving-style factor gamma.
scoring:
  method: mean
