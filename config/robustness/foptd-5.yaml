# A plant for docs/choosing-a-law.md: the model is the plant exactly (the map's grid supplies
# the mismatch). smcrt robustness config/robustness/foptd-5.yaml --loop x1 --out DIR
description: "FOPTD plant, theta/tau = 5, model exact"
scan: {period: 0.5}
drivers:
  plant:
    kind: sim
    channels:
      - plant: {name: foptd, gain: 1.0, tau: 10.0, dead_time: 50}
        actuator: u
        sensor: y
loops:
  x1:
    law: imsmc
    model: {kind: foptd, gain: 1.0, tau: 10.0, dead_time: 50}
    tuning: auto
    pv: y
    op: u
    op_low: -5.0
    op_high: 5.0
    sp_low: -10.0
    sp_high: 10.0
    initial_mode: auto
