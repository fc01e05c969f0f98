# Override (selector) control: a flow controller limited by a pressure override
# (runtime/selector.py, docs/control-laws.md "Override selection"). One valve fv1 sets a flow
# F1 (FOPTD gain 1 m3/h per %, tau 4 s, dead time 1 s) and a pressure P1 (gain 0.1 bar per %,
# tau 15 s, dead time 3 s). FIC1 controls the flow, PIC1 holds the pressure at its limit
# 6 bar; the low select FV1 gives the valve the lower of their outputs. Both laws close their
# samples with the selected output (external reset feedback): the deselected loop does not
# wind up and takes over without a bump. In the scenario a restriction downstream (a load of
# +25 % at the pressure's input from 100 s to 350 s) drives the pressure towards 8 bar: PIC1
# takes over and closes the valve to about 35 %, and hands back to FIC1 when it goes.
#
#   smcrt sim config/examples/override.yaml      # IAE per phase; status shows selected
description: "Low select: FIC1 (flow) limited by the pressure override PIC1 on one valve"

scan:
  period: 0.25              # s

drivers:
  plant:
    kind: sim
    channels:
      - {plant: {name: foptd, gain: 1.0, tau: 4.0, dead_time: 1.0}, actuator: fv1, sensor: f1,
         u0: 40.0, y0: 40.0}
      - {plant: {name: foptd, gain: 0.1, tau: 15.0, dead_time: 3.0}, actuator: fv1, sensor: p1,
         u0: 40.0, y0: 4.0}
    inputs: [{name: f1, unit: m3/h}, {name: p1, unit: bar}]
    outputs: [{name: fv1, unit: "%"}]

loops:
  FIC1:                     # the flow controller (selected normally)
    law: imc
    model: {kind: foptd, gain: 1.0, tau: 4.0, dead_time: 1.0}
    tuning: auto
    pv: f1
    sp_ramp: 1.0            # m3/h per s
    op_low: 0.0
    op_high: 100.0
    initial_mode: auto
    initial_sp: 40.0
    initial_output: 40.0
  PIC1:                     # the pressure override: its set point is the limit
    law: imc
    model: {kind: foptd, gain: 0.1, tau: 15.0, dead_time: 3.0}
    tuning: auto
    pv: p1
    op_low: 0.0
    op_high: 100.0
    initial_mode: auto
    initial_sp: 6.0
    initial_output: 40.0

selectors:
  FV1:
    select: low
    loops: [FIC1, PIC1]
    output: fv1
    safe_output: 0.0        # no loop can be selected: the valve shuts

sim:
  scenario: override.scenario.yaml
