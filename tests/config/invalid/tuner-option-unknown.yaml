# invalid: a tuner option that the law's tuning rule does not take
# expect: {file}:15:21: loops.tic1.tuner_options.lamda: not an option of the imsmc tuning rule (did you mean 'lam'?); options: lam, kd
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
    tuner_options: {lamda: 0.1}
    pv: y
    op: u
