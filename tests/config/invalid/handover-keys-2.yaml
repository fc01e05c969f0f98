# invalid: a heartbeat on a point its driver does not have, a toggle with a modulo, misspelt keys
# expect: {file}:19:17: heartbeat.plc.output: driver 'plc' has no output named 'hbb' (did you mean 'hb'?)
# expect: {file}:20:17: heartbeat.io2.output: output 'hb2' has a scaling: a heartbeat writes raw counts; remove it
# expect: {file}:20:44: heartbeat.io2.modulo: a toggle has no modulo (it writes 0 and 1)
# expect: {file}:28:12: loops.tic1.track.input: required key is missing
# expect: {file}:28:13: loops.tic1.track.inptu: unknown key (did you mean 'input'?)
scan: {period: 0.1}
drivers:
  plc:
    kind: modbus_tcp
    host: 127.0.0.1
    inputs: [{name: y, register: 0, encoding: float32}]
    outputs: [{name: u, register: 100, encoding: float32}, {name: hb, register: 102}]
  io2:
    kind: modbus_tcp
    host: 127.0.0.1
    outputs: [{name: hb2, register: 0, scaling: {raw: [0, 100], eu: [0, 1]}}]
heartbeat:
  plc: {output: hbb}
  io2: {output: hb2, kind: toggle, modulo: 4}
loops:
  tic1:
    law: pid
    model: {kind: foptd, gain: 1.0, tau: 2.0, dead_time: 0.2}
    tuning: {kc: 1.0, ti: 2.0}
    pv: y
    op: u
    track: {inptu: y}
