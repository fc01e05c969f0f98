# The plant simulator's SPEC for plc-handover.yaml (smcrt sim-plant), in real time: a first
# order plant behind the Modbus map of driver 'plc', and a fallback PLC (sim_plant/plc.py)
# between the runtime's registers and the plant's actuator.
#
#   smcrt sim-plant config/examples/plc-handover.plant.yaml [--modbus 127.0.0.1:PORT]
description: "FOPTD plant (K 1, tau 2 s, theta 0.2 s) with a fallback PLC on loop tic1"
device:
  dt: 0.01
  channels:
    - {plant: {name: foptd, gain: 1.0, tau: 2.0, dead_time: 0.2}, actuator: u, sensor: y}
runtime_config: plc-handover.yaml
modbus: {driver: plc}
plc:
  - heartbeat: hb           # the runtime's heartbeat register
    runtime_output: u       # the runtime's output register (also the plant's actuator)
    pv: y
    track: plc_u            # published: the output the PLC selected
    in_control: plc_active  # published: 1 while the PLC drives the actuator
    heartbeat_timeout: 1.0  # s without a change: the PLC takes over
    cycle: 0.05             # s, the PLC's scan
    kp: 0.8                 # the PLC's own PI (velocity form)
    ti: 2.5                 # s
    out_low: 0.0
    out_high: 100.0
    handback_beats: 5       # heartbeats in a row before the hand-back
    handback_tolerance: 0.01   # the runtime's output must match the PLC's within this
    handback_timeout: 5.0   # s; else the PLC resumes its PI and counts again
