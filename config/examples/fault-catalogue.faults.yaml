# The fault catalogue (docs/fault-catalogue.md): every abnormal situation of a link or a
# transmitter that the runtime must handle, driven in SIL over the real drivers (Modbus TCP to
# the plant simulator's server, CAN to its node on a virtual bus), each with what the runtime
# must do: the PV quality and reason it shows, the action (the fallback it latches), the alarms
# it raises, how soon it is back in normal control, and that the other loop is not disturbed.
#
#   smcrt faults config/examples/fault-catalogue.faults.yaml [--only NAME] [--markdown FILE]
#
# Each event is a scenario event (runtime/scenario_format.py) without 'at': the runner applies
# the faults one after the other, 'gap' s apart. The loops (fault-catalogue.yaml) use
# bad_pv_action hold, bad_pv_delay 1 s and auto_return 2 s; the Modbus driver a 50 ms timeout
# and a reconnect backoff from 0.1 to 1 s; the CAN input a max_age of 0.5 s.
description: "Every link and transmitter fault over Modbus TCP and CAN, with the expected handling"
runtime_config: fault-catalogue.yaml
plants:
  modbus: fault-catalogue.modbus.plant.yaml
  can: fault-catalogue.can.plant.yaml
settle: 10                  # s of normal control first
gap: 5                      # s from a fault's end to the next fault
undisturbed: {TIC1: 2.0, FIC2: 1.0}    # |SP - PV| a loop keeps while the fault is elsewhere

faults:
  # ---- Modbus TCP (TIC1, driver plc) --------------------------------------------------------
  - name: server killed
    event: {transport: modbus, fault: server_down, duration: 2}
    expect: {loop: TIC1, quality: [bad], reason: [comms_lost], action: hold,
             alarms: [bad_pv, comms:plc, fallback], recovery: 4}
  - name: server hung
    event: {transport: modbus, fault: frames_stop, duration: 2}
    expect: {loop: TIC1, quality: [bad], reason: [timeout, comms_lost], action: hold,
             alarms: [bad_pv, comms:plc, fallback], recovery: 4}
  - name: slow replies within the timeout
    event: {transport: modbus, fault: frames_delay, delay: 0.01, duration: 2}
    expect: {loop: TIC1}
  - name: slow replies beyond the timeout
    event: {transport: modbus, fault: frames_delay, delay: 0.2, duration: 2}
    expect: {loop: TIC1, quality: [bad], reason: [timeout, comms_lost], action: hold,
             alarms: [bad_pv, comms:plc, fallback], recovery: 4}
  - name: malformed replies
    event: {transport: modbus, fault: malformed, duration: 2}
    expect: {loop: TIC1, quality: [bad], reason: [malformed_reply, comms_lost], action: hold,
             alarms: [bad_pv, comms:plc, fallback], recovery: 4}
  - name: link blip shorter than bad_pv_delay
    event: {transport: modbus, fault: server_down, duration: 0.2}
    expect: {loop: TIC1, quality: [bad], reason: [comms_lost], action: none,
             alarms: [bad_pv, comms:plc], recovery: 2}
  - name: out of range high (20.8 mA)
    event: {sensor: TT1, fault: current, ma: 20.8, duration: 2}
    expect: {loop: TIC1, quality: [out_of_range], reason: [above_range], action: hold,
             alarms: [bad_pv, fallback], recovery: 3}
  - name: NE 43 failure low (3.5 mA)
    event: {sensor: TT1, fault: transmitter_fail, level: low, duration: 2}
    expect: {loop: TIC1, quality: [bad], reason: [sensor_failure], action: hold,
             alarms: [bad_pv, fallback], recovery: 3}
  # ---- CAN (FIC2, driver can0) --------------------------------------------------------------
  - name: silence
    event: {transport: can, fault: frames_stop, duration: 2}
    expect: {loop: FIC2, quality: [stale], reason: [stale], action: hold,
             alarms: [bad_pv, comms:can0, fallback], recovery: 3.5}
  - name: late frames within max_age
    event: {transport: can, fault: frames_delay, delay: 0.2, duration: 2}
    expect: {loop: FIC2}
  - name: wrong DLC
    event: {transport: can, fault: wrong_dlc, dlc: 4, duration: 2}
    expect: {loop: FIC2, quality: [bad], reason: [wrong_dlc], action: hold,
             alarms: [bad_pv, fallback], recovery: 3}
  - name: remote frames (RTR)
    event: {transport: can, fault: remote_frames, duration: 2}
    expect: {loop: FIC2}
  - name: bus down (bus-off)
    event: {transport: can, fault: bus_off, duration: 2}
    expect: {loop: FIC2, quality: [bad], reason: [bus_off], action: hold,
             alarms: [bad_pv, comms:can0, fallback], recovery: 3.5}
  - name: out of range low (3.7 mA)
    event: {sensor: FT2, fault: current, ma: 3.7, duration: 2}
    expect: {loop: FIC2, quality: [out_of_range], reason: [below_range], action: hold,
             alarms: [bad_pv, fallback], recovery: 3}
  - name: NE 43 failure high (21.5 mA)
    event: {sensor: FT2, fault: transmitter_fail, level: high, duration: 2}
    expect: {loop: FIC2, quality: [bad], reason: [sensor_failure], action: hold,
             alarms: [bad_pv, fallback], recovery: 3}
