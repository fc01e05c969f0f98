# invalid: the heartbeat and track keys of the PLC hand-over (docs/plc-handover.md), each wrong
# expect: {file}:38:3: heartbeat.plcx: no driver named 'plcx' (did you mean 'plc'?) (drivers: plc, io2, io3, io4, io5): a heartbeat is written through the driver it is listed under
# expect: {file}:39:17: heartbeat.plc.output: output 'hb' has a safe_value: a heartbeat must stop when the runtime stops, not be written on stop; remove it
# expect: {file}:40:17: heartbeat.io2.output: 'a' is an input of driver 'io2'; a heartbeat is written: name one of its outputs
# expect: {file}:41:28: heartbeat.io3.modulo: 65536 is beyond the range of the int16 register of 'c' (32768 values)
# expect: {file}:42:17: heartbeat.io4.output: 'e' is written by loop 'tic2'; the heartbeat needs a point of its own
# expect: {file}:43:17: heartbeat.io5.output: 'u' is an output of driver 'plc', not of 'io5'
# expect: {file}:51:20: loops.tic1.track.input: 'u' is an output of driver 'plc'; it must be an input
# expect: {file}:51:31: loops.tic1.track.active: no driver has an input named 'plc_activ'
scan: {period: 0.1}
drivers:
  plc:
    kind: modbus_tcp
    host: 127.0.0.1
    inputs:
      - {name: y, register: 0, encoding: float32}
      - {name: plc_u, register: 2, encoding: float32}
    outputs:
      - {name: u, register: 100, encoding: float32}
      - {name: hb, register: 102, safe_value: 0}
  io2:
    kind: modbus_tcp
    host: 127.0.0.1
    inputs: [{name: a, register: 0}]
  io3:
    kind: modbus_tcp
    host: 127.0.0.1
    outputs: [{name: c, register: 0, encoding: int16}]
  io4:
    kind: modbus_tcp
    host: 127.0.0.1
    outputs: [{name: e, register: 0}]
  io5:
    kind: modbus_tcp
    host: 127.0.0.1
    outputs: [{name: f, register: 0}]
heartbeat:
  plcx: {output: hb}
  plc: {output: hb}
  io2: {output: a}
  io3: {output: c, modulo: 65536}
  io4: {output: e}
  io5: {output: u}
loops:
  tic1:
    law: pid
    model: {kind: foptd, gain: 1.0, tau: 2.0, dead_time: 0.2}
    tuning: {kc: 1.0, ti: 2.0}
    pv: y
    op: u
    track: {input: u, active: plc_activ}
  tic2:
    law: pid
    model: {kind: foptd, gain: 1.0, tau: 2.0, dead_time: 0.2}
    tuning: {kc: 1.0, ti: 2.0}
    pv: y
    op: e
    track: {input: plc_u}
