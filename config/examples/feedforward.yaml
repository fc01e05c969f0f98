# Feedforward on a long-dead-time process: two identical loops side by side, TIC1 without and
# TIC1FF with feedforward from the measured load (runtime/feedforward.py, docs/control-laws.md
# "Feedforward"). The plants (FOPTD, gain 1, tau 10 s, dead time 20 s: dead time twice the lag)
# take a load step of +10 % at their input at 200 s (the scenario); each channel measures its
# load (load_sensor). The load enters where the output does, so the ideal feedforward is the static
# gain -Kd/Kp = -1: it cancels the load before the dead time shows it.
#
#   smcrt sim config/examples/feedforward.yaml      # the load-phase IAE of each loop
description: "Feedforward from a measured load: TIC1 (none) beside TIC1FF (gain -1)"

scan:
  period: 0.5               # s

drivers:
  plant:
    kind: sim
    channels:
      - {plant: {name: foptd, gain: 1.0, tau: 10.0, dead_time: 20.0}, actuator: u1, sensor: y1,
         u0: 50.0, y0: 50.0, load_sensor: d1}
      - {plant: {name: foptd, gain: 1.0, tau: 10.0, dead_time: 20.0}, actuator: u2, sensor: y2,
         u0: 50.0, y0: 50.0, load_sensor: d2}
    inputs: [{name: y1, unit: degC}, {name: y2, unit: degC}, {name: d1, unit: "%"},
             {name: d2, unit: "%"}]
    outputs: [{name: u1, unit: "%"}, {name: u2, unit: "%"}]

loops:
  TIC1:                     # feedback only
    law: imsmc
    model: {kind: foptd, gain: 1.0, tau: 10.0, dead_time: 20.0}
    tuning: auto
    pv: y1
    op: u1
    op_low: 0.0
    op_high: 100.0
    initial_mode: auto
    initial_sp: 50.0
    initial_output: 50.0
  TIC1FF:                   # the same, with feedforward from the measured load d2
    law: imsmc
    model: {kind: foptd, gain: 1.0, tau: 10.0, dead_time: 20.0}
    tuning: auto
    pv: y2
    op: u2
    op_low: 0.0
    op_high: 100.0
    initial_mode: auto
    initial_sp: 50.0
    initial_output: 50.0
    ff: {input: d2, gain: -1.0}

sim:
  scenario: feedforward.scenario.yaml
