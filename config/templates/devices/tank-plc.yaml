# Device map of the tank PLC (Modbus TCP), included by modbus-tcp.yaml with
#   plc: !include devices/tank-plc.yaml
# Register addresses are 0-based protocol addresses.
kind: modbus_tcp
host: 127.0.0.1           # loopback: a PLC simulator or gateway on this machine
port: 5020
device_id: 1
timeout: 0.1              # s per request, within the scan's io budget (100 ms): a PLC on
                          # the same LAN answers in a few ms, a loaded PC takes its reply
                          # late (0.05 s timed out under CPU load); a late reply closes the
                          # link and the loop rides the reconnect out on bad_pv_delay
inputs:
  - name: LT101           # tank level, 4-20 mA transmitter on an S7-style card
    register: 0
    table: input
    scaling: {type: 4-20mA, eu: [0, 100], raw: [0, 27648]}
    unit: "%"
  - name: FT101           # inflow, float32 already in engineering units
    register: 2
    table: input
    encoding: float32
    scaling: {type: identity, eu: [0, 50]}
    unit: "m3/h"
outputs:
  - name: FV101           # inlet valve, 0-27648 = 0-100 %
    register: 100
    scaling: {type: linear, raw: "0-27648", eu: [0, 100]}
    unit: "%"
    safe_value: 0.0       # valve closed on shutdown and on a watchdog trip
