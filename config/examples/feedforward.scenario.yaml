# The runtime's side of feedforward.yaml: a set-point step of +5 degC at 10 s on both loops,
# then a load step of +10 % at the input of both plants at 200 s (measured by d1 and d2).
description: "set-point step at 10 s, load step at 200 s"
duration: 500
events:
  - {at: 10, loop: TIC1, sp: 55.0, name: set-point step}
  - {at: 10, loop: TIC1FF, sp: 55.0}
  - {at: 200, sensor: y1, load: 10.0, name: load step}
  - {at: 200, sensor: y2, load: 10.0}
