# Checklist for Trust between People and Automation (Jian, Bisantz & Drury, 2000).
# Item wording is the published wording with one adaptation, stated in
# `adaptation` below. Scoring: see docs/questionnaires.md.
id: jian_trust
version: 1
title: Trust in the automated vehicle
status: published wording
citation: >-
  Jian, J.-Y., Bisantz, A. M., & Drury, C. G. (2000). Foundations for an empirically
  determined scale of trust in automated systems. International Journal of Cognitive
  Ergonomics, 4(1), 53-71. https://doi.org/10.1207/S15327566IJCE0401_04
adaptation: >-
  "The system" is replaced by "the automated vehicle" in every item (and "the system's"
  by "the automated vehicle's"); nothing else in the item wording is changed. The
  instructions below are the lab's own, not the published instructions. Items are
  presented in the published order.
instructions: >-
  Think about the automated vehicle that just merged from the on-ramp. For each
  statement, choose the point that best describes your feeling or impression,
  from 1 (not at all) to 7 (extremely).
scale:
  points: 7
  min: 1
  anchors:
    1: not at all
    7: extremely
subscales:
  - id: distrust
    title: Distrust (items 1-5, not reversed; high means much distrust)
    apply_reverse: false
  - id: trust
    title: Trust (items 6-12)
    apply_reverse: true
items:
  - {id: q01, type: likert, subscale: distrust, reverse: true, text: The automated vehicle is deceptive.}
  - {id: q02, type: likert, subscale: distrust, reverse: true, text: The automated vehicle behaves in an underhanded manner.}
  - {id: q03, type: likert, subscale: distrust, reverse: true, text: "I am suspicious of the automated vehicle's intent, action, or outputs."}
  - {id: q04, type: likert, subscale: distrust, reverse: true, text: I am wary of the automated vehicle.}
  - {id: q05, type: likert, subscale: distrust, reverse: true, text: "The automated vehicle's actions will have a harmful or injurious outcome."}
  - {id: q06, type: likert, subscale: trust, text: I am confident in the automated vehicle.}
  - {id: q07, type: likert, subscale: trust, text: The automated vehicle provides security.}
  - {id: q08, type: likert, subscale: trust, text: The automated vehicle has integrity.}
  - {id: q09, type: likert, subscale: trust, text: The automated vehicle is dependable.}
  - {id: q10, type: likert, subscale: trust, text: The automated vehicle is reliable.}
  - {id: q11, type: likert, subscale: trust, text: I can trust the automated vehicle.}
  - {id: q12, type: likert, subscale: trust, text: I am familiar with the automated vehicle.}
# Total: mean of the 12 items after reversing items 1-5 (8 - answer), 1..7.
# Normalised: (mean - 1) / 6, in [0, 1]; the protocol's trust threshold applies to it.
scoring:
  method: mean
