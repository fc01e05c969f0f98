# Split range, heating and cooling of one temperature (runtime/split_range.py,
# docs/control-laws.md "Split range"). Two identical processes: a heater (gain +1 degC/%) and
# a cooler (gain -1 degC/%) act on one temperature (the cooler's channel adds_to it), both
# FOPTD tau 20 s, dead time 4 s. TIC1 has the heater only; TIC2 splits its output: 0-49 %
# opens the cooler (100 -> 0 %), 51-100 % the heater (0 -> 100 %), a gap of 2 % between them.
# The scenario's heat load (+36 % of the heater at 200 s, gone at 500 s) needs cooling: TIC1's
# heater closes and the temperature runs away above SP; TIC2 moves into the cooling range.
#
#   smcrt sim config/examples/split-range.yaml      # the load-phase IAE of each loop
description: "Split range heat/cool: TIC1 (heater only) beside TIC2 (cooler 0-49 %, heater 51-100 %)"

scan:
  period: 0.5               # s

drivers:
  plant:
    kind: sim
    channels:
      - {plant: {name: foptd, gain: 1.0, tau: 20.0, dead_time: 4.0}, actuator: heat1, sensor: t1,
         u0: 30.0, y0: 50.0}
      - {plant: {name: foptd, gain: -1.0, tau: 20.0, dead_time: 4.0}, actuator: cool1,
         sensor: c1, u0: 0.0, adds_to: t1}
      - {plant: {name: foptd, gain: 1.0, tau: 20.0, dead_time: 4.0}, actuator: heat2, sensor: t2,
         u0: 30.0, y0: 50.0}
      - {plant: {name: foptd, gain: -1.0, tau: 20.0, dead_time: 4.0}, actuator: cool2,
         sensor: c2, u0: 0.0, adds_to: t2}
    inputs: [{name: t1, unit: degC}, {name: t2, unit: degC}, {name: c1, unit: degC},
             {name: c2, unit: degC}]
    outputs: [{name: heat1, unit: "%"}, {name: cool1, unit: "%"}, {name: heat2, unit: "%"},
              {name: cool2, unit: "%"}]

loops:
  TIC1:                     # the heater only (cool1 stays shut)
    law: imc
    model: {kind: foptd, gain: 1.0, tau: 20.0, dead_time: 4.0}
    tuning: auto
    pv: t1
    op: heat1
    op_low: 0.0
    op_high: 100.0
    initial_mode: auto
    initial_sp: 50.0
    initial_output: 30.0
  TIC2:                     # split range: the loop output 0-100 % over cooler and heater
    law: imc
    # per % of loop output: 100/49 % of valve per % of output, times 1 degC per % of valve
    model: {kind: foptd, gain: 2.0408, tau: 20.0, dead_time: 4.0}
    tuning: auto
    pv: t2
    split:
      - {output: cool2, op_range: [0.0, 49.0], out_range: [100.0, 0.0]}
      - {output: heat2, op_range: [51.0, 100.0], out_range: [0.0, 100.0]}
    initial_mode: auto
    initial_sp: 50.0
    initial_output: 65.7    # heater at 30 %: 51 + 30 * 49/100
    safe_output: 50.0       # in the gap: both shut

sim:
  scenario: split-range.scenario.yaml
