# A plant for docs/choosing-a-law.md: the model is the plant exactly (the map's grid supplies
# the mismatch). smcrt robustness config/robustness/foptd-1.5.yaml --loop x1 --out DIR
description: "FOPTD plant, theta/tau = 1.5 (the issue's commissioned plant: K 2.5, tau 30 s, theta 45 s), model exact"
scan: {period: 1.0}
drivers:
  plant:
    kind: sim
    channels:
      - plant: {name: foptd, gain: 2.5, tau: 30.0, dead_time: 45.0}
        actuator: u
        sensor: y
loops:
  x1:
    law: imsmc
    model: {kind: foptd, gain: 2.5, tau: 30.0, dead_time: 45.0}
    tuning: auto
    pv: y
    op: u
    op_low: -5.0
    op_high: 5.0
    sp_low: -10.0
    sp_high: 10.0
    initial_mode: auto
