# FIC2's plant as a CAN node for fault-catalogue.yaml (driver 'can0'): a FOPTD flow
# (0.8 m3/h per %, tau 2 s, dead time 0.5 s; 40 m3/h at 50 %) read by a 4-20 mA transmitter over
# 0-100 m3/h. Served by `smcrt faults` on the virtual bus of its process.
description: "FIC2's plant: FOPTD flow, 4-20 mA transmitter, CAN"
device:
  dt: 0.01
  channels:
    - plant: {name: foptd, gain: 0.8, tau: 2.0, dead_time: 0.5}
      actuator: FV2
      sensor: FT2
      u0: 50.0
      y0: 40.0
      sensor_model: {transmitter: {eu: [0, 100]}}
runtime_config: fault-catalogue.yaml
can: {driver: can0}
