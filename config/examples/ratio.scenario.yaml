# The runtime's side of ratio.yaml: FIC1 closes its ratio cascade at 50 s; the wild flow FW
# steps +10 at 100 s and -20 at 300 s (a load at the wild feed's input); the operator sets
# FIC1's ratio to 0.6 at 400 s.
description: "cascade at 50 s, wild-flow steps at 100 s and 300 s, ratio 0.6 at 400 s"
duration: 500
events:
  - {at: 50, loop: FIC1, mode: cascade, name: ratio cascade closed}
  - {at: 100, sensor: FW, load: 10.0, name: wild flow up}
  - {at: 300, sensor: FW, load: -10.0, name: wild flow down}
  - {at: 400, loop: FIC1, ratio: 0.6, name: ratio 0.6}
