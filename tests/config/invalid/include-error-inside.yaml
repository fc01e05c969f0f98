# invalid: an error inside an included device map names that file (the plant grammar reports a
# channel's first error: the misspelt key, whose suggestion is the missing one)
# expect: tests/config/invalid/devices/bad-plant.yaml:4:32: drivers.plant.channels[0].sensr: unknown key (did you mean 'sensor'?)
scan:
  period: 0.1
drivers:
  plant: !include devices/bad-plant.yaml
loops:
  tic1:
    law: imsmc
    model: {kind: foptd, gain: 1.0, tau: 1.3, dead_time: 5.68}
    tuning: {lam: 0.1, kd: 0.9, delta: 0.69}
    pv: y
    op: u
