# Ratio station: two identical flow loops side by side, FIC1 with its SP from a ratio station
# (SP = 0.5 * the wild flow FW, runtime/ratio.py, docs/control-laws.md "Ratio") and FIC2 at a
# fixed SP, the ratio an operator set once (0.5 * 40 = 20). The wild flow (an uncontrolled
# feed, FOPTD gain 1, tau 5 s, measured by FW) steps from 40 to 50 at 100 s and down to 30 at
# 300 s (the scenario); FIC1 follows at the ratio, FIC2 keeps 20: the ratio error
# |PV - 0.5 FW| of each loop is what the example measures (docs/control-laws.md "Ratio").
# FIC1 starts in AUTO and closes the cascade at 50 s: the ratio, tracking the SP until then,
# is 0.5 and the SP does not move at the switch; at 400 s the operator sets the ratio 0.6.
#
#   smcrt sim config/examples/ratio.yaml      # the IAE of each loop and phase
description: "Ratio station: FIC1 (SP = 0.5 x wild flow FW) beside FIC2 (fixed SP)"

scan:
  period: 0.5               # s

drivers:
  plant:
    kind: sim
    channels:
      - {plant: {name: foptd, gain: 1.0, tau: 5.0, dead_time: 0.0}, actuator: uw, sensor: FW,
         u0: 40.0, y0: 40.0}
      - {plant: {name: foptd, gain: 0.8, tau: 4.0, dead_time: 2.0}, actuator: u1, sensor: F1,
         u0: 50.0, y0: 20.0}
      - {plant: {name: foptd, gain: 0.8, tau: 4.0, dead_time: 2.0}, actuator: u2, sensor: F2,
         u0: 50.0, y0: 20.0}
    inputs: [{name: FW, unit: "m3/h"}, {name: F1, unit: "m3/h"}, {name: F2, unit: "m3/h"}]
    outputs: [{name: uw, unit: "%"}, {name: u1, unit: "%"}, {name: u2, unit: "%"}]

loops:
  FIC1:                     # SP = ratio x FW (in CASCADE)
    law: imsmc
    model: {kind: foptd, gain: 0.8, tau: 4.0, dead_time: 2.0}
    tuning: auto
    pv: F1
    op: u1
    op_low: 0.0
    op_high: 100.0
    sp_low: 0.0
    sp_high: 60.0
    initial_mode: auto
    initial_sp: 20.0
    initial_output: 50.0
    ratio: {input: FW, initial: 0.5, limits: [0.2, 1.0]}
  FIC2:                     # the same loop at a fixed SP
    law: imsmc
    model: {kind: foptd, gain: 0.8, tau: 4.0, dead_time: 2.0}
    tuning: auto
    pv: F2
    op: u2
    op_low: 0.0
    op_high: 100.0
    sp_low: 0.0
    sp_high: 60.0
    initial_mode: auto
    initial_sp: 20.0
    initial_output: 50.0

sim:
  scenario: ratio.scenario.yaml
