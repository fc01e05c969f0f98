# invalid: a model the law refuses (the classical SMC needs a dead time)
# expect: {file}:13:12: loops.tic1.model: law smc refused the model: dead_time (t0) of the model must be > 0 for the classical SMC: its second-order model comes from the dead time, 1/(t0 s + 1)
scan:
  period: 0.1
drivers:
  plant:
    kind: sim
    channels:
      - {plant: eq36, actuator: u, sensor: y}
loops:
  tic1:
    law: smc
    model: {kind: foptd, gain: 1.0, tau: 1.3, dead_time: 0}
    tuning: {lam1: 1.0, lam0: 0.25, kd: 0.5, delta: 0.7}
    pv: y
    op: u
