# The runtime's side of split-range.yaml: a set-point step of +5 degC at 10 s on both loops,
# then a heat load of +36 % (of the heater) at 200 s, gone at 500 s.
description: "set-point step at 10 s, heat load at 200 s, load gone at 500 s"
duration: 800
events:
  - {at: 10, loop: TIC1, sp: 55.0, name: set-point step}
  - {at: 10, loop: TIC2, sp: 55.0}
  - {at: 200, sensor: t1, load: 36.0, name: heat load}
  - {at: 200, sensor: t2, load: 36.0}
  - {at: 500, sensor: t1, load: 0.0, name: load gone}
  - {at: 500, sensor: t2, load: 0.0}
