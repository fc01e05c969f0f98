# TIC1's plant behind the Modbus map of fault-catalogue.yaml (driver 'plc'): a FOPTD
# temperature (1.5 degC per %, tau 4 s, dead time 1 s; 100 degC at 50 %) read by a 4-20 mA
# transmitter over 0-200 degC. Served by `smcrt faults` (or alone: smcrt sim-plant FILE).
description: "TIC1's plant: FOPTD temperature, 4-20 mA transmitter, Modbus TCP"
device:
  dt: 0.01
  channels:
    - plant: {name: foptd, gain: 1.5, tau: 4.0, dead_time: 1.0}
      actuator: TV1
      sensor: TT1
      u0: 50.0
      y0: 100.0
      sensor_model: {transmitter: {eu: [0, 200]}}
runtime_config: fault-catalogue.yaml
modbus: {driver: plc}
