# The runtime's side of the fault catalogue (fault-catalogue.faults.yaml, docs/fault-catalogue.md):
# two loops, each on its own link: TIC1 over Modbus TCP, FIC2 over CAN, both reading 4-20 mA
# transmitters (raw mA on the wire, NE 43 classification by the point's scaling), both in AUTO
# at their set point. A fault on one link must leave the other loop undisturbed.
#
#   smcrt faults config/examples/fault-catalogue.faults.yaml      # runs every fault, ~3 min
#
# The plants are served by the runner in its own process: fault-catalogue.modbus.plant.yaml on
# an ephemeral port (the runner sets drivers.plc.port) and fault-catalogue.can.plant.yaml as a
# node on the python-can virtual bus below.
description: "Fault catalogue: TIC1 over Modbus TCP, FIC2 over CAN, 4-20 mA transmitters"

scan:
  period: 0.1               # s
  io_budget: 0.5            # each driver call may take 50 ms of the scan

drivers:
  plc:
    kind: modbus_tcp
    host: 127.0.0.1
    port: 5020              # the runner serves the plant on an ephemeral port and sets this
    device_id: 1
    timeout: 0.05           # s per request (the io budget caps it anyway)
    connect_timeout: 0.5
    backoff_min: 0.1        # s between reconnects after a failure, doubling ...
    backoff_max: 1.0        # ... up to 1 s
    inputs:
      - {name: TT1, register: 0, encoding: float32, unit: degC,
         scaling: {type: 4-20mA, eu: [0, 200]}}          # raw: loop current, mA
    outputs:
      - {name: TV1, register: 100, encoding: float32, unit: "%", safe_value: 0.0}
  can0:
    kind: can
    interface: virtual      # the runner's node shares this bus in its process
    channel: fault-catalogue
    inputs:
      - {name: FT2, id: 0x101, start: 0, length: 64, float: true, unit: m3/h, max_age: 0.5,
         scaling: {type: 4-20mA, eu: [0, 100]}}          # raw: loop current, mA
    outputs:
      - {name: FV2, id: 0x201, start: 0, length: 64, float: true, unit: "%", safe_value: 0.0}

loops:
  TIC1:                     # temperature over Modbus TCP
    law: imsmc
    model: {kind: foptd, gain: 1.5, tau: 4.0, dead_time: 1.0}   # degC per % valve
    tuning: auto
    pv: TT1
    op: TV1
    op_low: 0.0
    op_high: 100.0
    initial_mode: auto
    initial_sp: 100.0
    initial_output: 50.0
    bad_pv_action: hold
    bad_pv_delay: 1.0       # s: a blip shorter than this holds the valve, no fallback
    auto_return: 2.0        # s of good PV before a latched fallback returns to AUTO
    alarms: {pv_high: 190.0, pv_low: 10.0, deviation: 20.0, deadband: 1.0}
  FIC2:                     # flow over CAN
    law: imsmc
    model: {kind: foptd, gain: 0.8, tau: 2.0, dead_time: 0.5}   # m3/h per % valve
    tuning: auto
    pv: FT2
    op: FV2
    op_low: 0.0
    op_high: 100.0
    initial_mode: auto
    initial_sp: 40.0
    initial_output: 50.0
    bad_pv_action: hold
    bad_pv_delay: 1.0
    auto_return: 2.0
    alarms: {pv_high: 95.0, pv_low: 5.0, deviation: 20.0, deadband: 1.0}
