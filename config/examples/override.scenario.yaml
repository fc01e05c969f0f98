# The runtime's side of override.yaml: flow set point 55 m3/h at 20 s (ramped; pressure 5.5
# bar, under the limit: FIC1 selected); a restriction downstream from 100 s (a load of +25 % at
# the pressure plant's input: 8 bar at 55 m3/h) makes PIC1 take over; it is gone at 350 s and
# FIC1 takes back.
description: "flow SP 55 at 20 s; pressure load 100-350 s (override takes over, hands back)"
duration: 600
events:
  - {at: 20, loop: FIC1, sp: 55.0, name: flow up}
  - {at: 100, sensor: p1, load: 25.0, name: restriction}
  - {at: 350, sensor: p1, load: 0.0, name: restriction gone}
