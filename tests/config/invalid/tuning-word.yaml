# invalid: a word where the law takes a number
# expect: {file}:14:19: loops.tic1.tuning.lam: must be a number (got 'fast')
scan:
  period: 0.1
drivers:
  plant:
    kind: sim
    channels:
      - {plant: eq36, actuator: u, sensor: y}
loops:
  tic1:
    law: imsmc
    model: {kind: foptd, gain: 1.0, tau: 1.3, dead_time: 5.68}
    tuning: {lam: fast, kd: 0.9, delta: 0.69}
    pv: y
    op: u
