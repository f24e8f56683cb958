# Demographics. The wording is the lab's own: review it (in particular the gender
# options) with your ethics board before a study.
id: demographics
version: 1
title: About you
status: lab draft, edit before use
citation: null
instructions: Please tell us a little about yourself and your driving.
items:
  - id: age_years
    type: number
    text: How old are you?
    unit: years
    min: 16
    max: 100
    integer: true
  - id: gender
    type: choice
    text: What is your gender?
    options:
      - {value: female, label: Female}
      - {value: male, label: Male}
      - {value: another, label: Non-binary or another gender}
      - {value: prefer_not_to_say, label: Prefer not to say}
  - id: years_licensed
    type: number
    text: For how many years have you held a driving licence? (0.5 for six months)
    unit: years
    min: 0
    max: 80
  - id: annual_mileage_km
    type: number
    text: About how many kilometres do you drive in a year? Your best estimate is fine.
    unit: km
    min: 0
    max: 200000
    integer: true
scoring:
  method: none
