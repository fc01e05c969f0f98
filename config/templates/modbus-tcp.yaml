# A level loop on a Modbus TCP PLC. This file validates as shipped; to RUN it, a Modbus TCP
# server (the PLC, or a simulator) must listen on 127.0.0.1:5020 with the registers of
# devices/tank-plc.yaml:
#
#   smcrt validate config/templates/modbus-tcp.yaml
#   smcrt run config/templates/modbus-tcp.yaml --duration 60     # needs the peer running
#
# Without a peer the driver reconnects in the background, the PV is BAD (comms_lost) and the
# loop holds its output, as it would on a plant.
description: "Tank level LIC101 on a Modbus TCP PLC (needs a peer on 127.0.0.1:5020 to run)"

scan:
  period: 0.2
  watchdog_factor: 10       # a scan longer than 2 s drives the outputs to their safe values
  io_budget: 0.5            # each driver call may take 50 % of the period (100 ms)
  realtime:
    freeze_gc: true
  tasks:
    main: {}
    slow: {period: 1.0, phase: 3}

drivers:
  plc: !include devices/tank-plc.yaml

loops:
  LIC101:
    law: imsmc
    model: {kind: foptd, gain: 0.8, tau: 120.0, dead_time: 30.0}   # % level per % valve
    tuning: auto
    task: slow              # 1 s is ample for a 120 s lag with 30 s dead time
    pv: LT101
    op: FV101
    op_low: 0.0
    op_high: 100.0
    op_rate: 5.0            # %/s
    sp_low: 10.0
    sp_high: 90.0
    sp_ramp: 0.5            # %/s
    pv_filter: 2.0          # s
    bad_pv_action: safe
    safe_output: 0.0
    bad_pv_delay: 3.0       # s: a reconnect or a late reply holds the valve, no fallback
    auto_return: 30.0       # s of good PV before a latched fallback returns to AUTO
    initial_mode: manual
    initial_sp: 50.0
    initial_output: 0.0
    alarms: {pv_high: 85.0, pv_low: 15.0, deviation: 10.0, deadband: 1.0}
