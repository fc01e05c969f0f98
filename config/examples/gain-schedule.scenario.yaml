# The runtime's side of gain-schedule.yaml: set-point steps on both loops, in the low region
# (40 -> 36 degC at 50 s), into the high region (-> 56 degC at 800 s) and back (-> 44 degC at
# 1600 s).
description: "set-point steps 40 -> 36 -> 56 -> 44 degC"
duration: 2400
events:
  - {at: 50, loop: TIC1S, sp: 36.0, name: low region}
  - {at: 50, loop: TIC1F, sp: 36.0, name: low region}
  - {at: 800, loop: TIC1S, sp: 56.0, name: into the high region}
  - {at: 800, loop: TIC1F, sp: 56.0, name: into the high region}
  - {at: 1600, loop: TIC1S, sp: 44.0, name: back down}
  - {at: 1600, loop: TIC1F, sp: 44.0, name: back down}
