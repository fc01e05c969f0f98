# Gain scheduling on a plant whose gain changes with the operating point: two identical
# mixing tanks (sim_plant.nonlinear.MixingTank: hot valve u, cold load stream 1 kg/s; the
# gain, lag and dead time all fall as the hot flow rises: K 0.53 degC/% at 40 degC, 0.42 at
# 44.7 degC, 0.19 at 56 degC) under IM-SMC. TIC1S schedules three parameter sets (the tank's
# models at those three points) on its set point: below 42 degC, below 50 degC, above
# (hysteresis 1 degC); on the SP, a set changes at an SP step, while the plant is still at
# its steady state, where the new law's bumpless start is exact. TIC1F keeps the 56 degC set
# (tuned where the plant is fast and its gain low) everywhere. The scenario steps both set
# points in the low region, then into the high one and back down (runtime/gain_schedule.py,
# docs/control-laws.md "Gain scheduling").
#
#   smcrt sim config/examples/gain-schedule.yaml      # the IAE of each loop and phase
description: "Gain scheduling: TIC1S (three sets on its SP) beside TIC1F (fixed, the 56 degC set)"

scan:
  period: 1.0               # s

drivers:
  plant:
    kind: sim
    channels:
      - {plant: {name: mixing_tank, flow: 1.5, temperature: 40.0}, actuator: u1, sensor: T1}
      - {plant: {name: mixing_tank, flow: 1.5, temperature: 40.0}, actuator: u2, sensor: T2}
    inputs: [{name: T1, unit: degC}, {name: T2, unit: degC}]
    outputs: [{name: u1, unit: "%"}, {name: u2, unit: "%"}]

loops:
  TIC1S:                    # scheduled on its PV
    law: imsmc
    model: {kind: foptd, gain: 0.192, tau: 20.0, dead_time: 20.0}
    tuning: auto
    pv: T1
    op: u1
    op_low: 0.0
    op_high: 100.0
    initial_mode: auto
    initial_sp: 40.0
    initial_output: 25.0
    schedule:
      variable: sp
      hysteresis: 1.0
      sets:
        - {below: 42.0, model: {kind: foptd, gain: 0.5333, tau: 33.33, dead_time: 33.33}}
        - {below: 50.0, model: {kind: foptd, gain: 0.4152, tau: 29.41, dead_time: 29.41}}
        - {model: {kind: foptd, gain: 0.192, tau: 20.0, dead_time: 20.0}}
  TIC1F:                    # the 56 degC set everywhere
    law: imsmc
    model: {kind: foptd, gain: 0.192, tau: 20.0, dead_time: 20.0}
    tuning: auto
    pv: T2
    op: u2
    op_low: 0.0
    op_high: 100.0
    initial_mode: auto
    initial_sp: 40.0
    initial_output: 25.0

sim:
  scenario: gain-schedule.scenario.yaml
