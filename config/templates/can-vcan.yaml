# A level loop over CAN on the Linux virtual interface vcan0 (SocketCAN), signals from a DBC
# plus one inline signal. This file validates as shipped; to RUN it, vcan0 must exist and a
# peer must send TankStatus (0x100) and receive ValveCmd (0x200):
#
#   sudo ip link add dev vcan0 type vcan && sudo ip link set vcan0 up
#   smcrt validate config/templates/can-vcan.yaml
#   smcrt run config/templates/can-vcan.yaml --duration 60      # needs the peer sending
#
# scripts/vcan-qemu runs a command in a QEMU guest that has vcan0, where no root is needed.
description: "Tank level over CAN (vcan0, DBC devices/tank.dbc); needs a peer to run"

scan:
  period: 0.05

drivers:
  can0:
    kind: can
    interface: socketcan
    channel: vcan0
    dbc: devices/tank.dbc          # relative to this file
    tx_mode: cyclic
    inputs:
      - {name: LT201, signal: Level, max_age: 0.5}    # STALE when no frame for 0.5 s
      - {name: TT201, signal: Temp, max_age: 0.5}
      - name: PT201                                    # inline signal, no DBC entry
        id: 0x300
        start: 0
        length: 16
        scale: 0.001
        min: 0
        max: 10
        max_age: 0.5
    outputs:
      - {name: FV201, signal: Valve, safe_value: 0.0}

loops:
  LIC201:
    law: pid
    model: {kind: foptd, gain: 0.8, tau: 120.0, dead_time: 30.0}
    tuning: auto
    pv: LT201
    op: FV201
    op_low: 0.0
    op_high: 100.0
    bad_pv_action: hold
    bad_pv_delay: 1.0         # s: two missed 0.5 s frames hold the valve, no fallback
    auto_return: 5.0          # back to AUTO after 5 s of GOOD PV
    startup_grace: 1.0        # before the first frame: hold without alarm (at most 1 s)
    initial_mode: manual
    initial_sp: 50.0
