# invalid: a tuner option that the law's tuning rule refuses
# expect: {file}:15:35: loops.tic1.tuner_options.kd: must be a finite number > 0 (got -0.5)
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
    tuning: auto
    tuner_options: {lam: 0.1, kd: -0.5}
    pv: y
    op: u
