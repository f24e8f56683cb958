# Consent page. The text is a generic draft: every lab must replace it with the
# wording its ethics board approved before a study.
id: consent
version: 1
title: Taking part in this study
status: lab draft, edit before use
citation: null
instructions: |-
  In this study you drive a simulated car on a motorway in your web browser. An
  automated vehicle will merge into the motorway from an on-ramp near you. After
  each merge we ask you a few questions about the automated vehicle.

  We record your driving inputs, the positions
  and speeds of the simulated vehicles, and your answers. We store them under a
  participant code, not your name.

  Taking part is voluntary. You may stop at any time by closing this page, without
  giving a reason. If you feel unwell (for example simulator sickness), stop and tell
  the experimenter.
items:
  - id: agree
    type: checkbox
    required: true
    text: I have read the information above and I agree to take part.
scoring:
  method: none
