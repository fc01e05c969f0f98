# A plant for docs/choosing-a-law.md: the model is the plant exactly (the map's grid supplies
# the mismatch). smcrt robustness config/robustness/ifoptd-2.5.yaml --loop l1 --out DIR
description: "IFOPTD plant, theta/tau = 2.5, model exact"
scan: {period: 0.1}
drivers:
  plant:
    kind: sim
    channels:
      - plant: {name: ifoptd, gain: 1.0, tau: 2.0, dead_time: 5.0}
        actuator: u
        sensor: y
loops:
  l1:
    law: spsmc
    model: {kind: ifoptd, gain: 1.0, tau: 2.0, dead_time: 5.0}
    tuning: auto
    pv: y
    op: u
    op_low: -5.0
    op_high: 5.0
    sp_low: -10.0
    sp_high: 10.0
    initial_mode: auto
