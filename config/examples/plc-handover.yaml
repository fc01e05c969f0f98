# Hand-over to a PLC (docs/plc-handover.md): the runtime writes a heartbeat with its outputs;
# a PLC watching it takes the loop over when it stops (runtime stopped, killed or stalled)
# and publishes the output it drives (plc_u) and whether it is in control (plc_active); the
# runtime starts from plc_u and tracks it while plc_active is 1, so the hand-back is
# bumpless. Real time, over Modbus TCP, with the simulated PLC of the plant simulator:
#
#   smcrt sim-plant config/examples/plc-handover.plant.yaml     # READY modbus=127.0.0.1:5021
#   smcrt run config/examples/plc-handover.yaml                 # Ctrl-C: the PLC takes over
#
# On another port: smcrt sim-plant ... --modbus 127.0.0.1:0 and
# smcrt run ... --set drivers.plc.port=PORT.
description: "One loop with a PLC fallback over Modbus TCP: heartbeat, track input (SIL)"

scan:
  period: 0.1               # s

drivers:
  plc:
    kind: modbus_tcp
    host: 127.0.0.1
    port: 5021
    timeout: 0.05           # s per request
    inputs:
      - {name: y, register: 0, encoding: float32}            # PV, input registers 0-1
      - {name: plc_u, register: 2, encoding: float32}        # the PLC's selected output
      - {name: plc_active, register: 4, encoding: uint16}    # 1: the PLC drives the valve
    outputs:
      - {name: u, register: 100, encoding: float32, on_stop: hold}   # runtime output 100-101
      - {name: hb, register: 102, encoding: uint16}          # heartbeat, same write request

heartbeat:
  plc: {output: hb, kind: counter, every: 1}   # +1 per scan, 0..65535 then 0

loops:
  tic1:
    law: pid
    model: {kind: foptd, gain: 1.0, tau: 2.0, dead_time: 0.2}
    tuning: {kc: 2.0, ti: 2.0}
    pv: y
    op: u
    op_low: 0.0
    op_high: 100.0
    initial_mode: auto
    initial_sp: 40.0
    track: {input: plc_u, active: plc_active}
