# invalid: on_stop is safe or hold, and a key of outputs only (every driver kind's points)
# expect: {file}:13:24: drivers.plant.inputs[0].on_stop: unknown key (on_stop is a key of outputs)
# expect: {file}:14:34: drivers.plant.outputs[0].on_stop: must be one of 'safe' or 'hold' (got 'keep')
# expect: {file}:19:64: drivers.plc.outputs[0].on_stop: must be one of 'safe' or 'hold' (got 'Hold')
scan:
  period: 0.1
drivers:
  plant:
    kind: sim
    channels:
      - {plant: eq36, actuator: u, sensor: y}
      - {plant: eq36, actuator: u2, sensor: y2}
    inputs: [{name: y, on_stop: hold}]
    outputs: [{name: u, on_stop: keep}]
  plc:
    kind: modbus_tcp
    host: 127.0.0.1
    port: 5020
    outputs: [{name: v, register: 100, safe_value: 0, on_stop: Hold}]
loops:
  tic1:
    law: imsmc
    model: {kind: foptd, gain: 1, tau: 1.3, dead_time: 5.68}
    tuning: {lam: 0.1, kd: 0.9, delta: 0.69}
    pv: y
    op: u
