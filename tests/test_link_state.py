"""Link state per driver (runtime/link_state.py): judged from each scan's samples, a COMMS
alarm with the reason, one log line when lost and one when back with the outage's length;
against a real Modbus TCP server (pymodbus, in a thread) that goes away and comes back."""

from __future__ import annotations

import logging
import time

from drivers.base import NAN, Sample
from drivers.modbus import ModbusTcpDriver
from drivers.quality import Quality, Reason
from runtime.alarms import AlarmSet
from runtime.clock import RealTimeClock
from runtime.link_state import LinkMonitor, link_down_reason
from tests.drivers.modbus_server import ServerThread
from tests.sil_wire.rig import loop_config, runtime


def _s(q: Quality, r: Reason = Reason.NONE) -> Sample:
    return Sample(NAN if q is Quality.BAD else 1.0, q, r, 0.0)


def test_what_says_the_link_is_down():
    good, bad_to = _s(Quality.GOOD), _s(Quality.BAD, Reason.TIMEOUT)
    answered = _s(Quality.BAD, Reason.EXCEPTION_RESPONSE)
    assert link_down_reason({"a": bad_to, "b": good}) is None          # one fresh: up
    assert link_down_reason({"a": bad_to, "b": bad_to}) == "timeout"
    assert link_down_reason({"a": answered, "b": bad_to}) == "timeout"
    assert link_down_reason({"a": answered}) is None                   # the device answered
    assert link_down_reason({"a": _s(Quality.STALE, Reason.STALE)}) == "stale"
    assert link_down_reason({"a": _s(Quality.OUT_OF_RANGE, Reason.ABOVE_RANGE)}) is None
    assert link_down_reason({}) is None


def test_lost_at_once_back_after_clear_after_one_outage_for_a_flapping_link(caplog):
    alarms = AlarmSet("runtime")
    m = LinkMonitor(["plc"], alarms, clear_after=1.0)
    down = {"x": _s(Quality.BAD, Reason.COMMS_LOST)}
    up = {"x": _s(Quality.GOOD)}
    caplog.set_level(logging.WARNING, "runtime.links")
    m.update("plc", up, 0.0)
    m.update("plc", down, 1.0)
    assert alarms.is_active("comms:plc") and alarms.alarms["comms:plc"].message == \
        "driver plc: link lost (comms_lost)"
    for k in range(10):                           # flapping every 0.1 s: still one outage
        m.update("plc", down if k % 2 else up, 1.1 + 0.1 * k)
    assert alarms.is_active("comms:plc") and m.links["plc"].outages == 1
    m.update("plc", up, 2.5)
    m.update("plc", up, 3.0)
    assert alarms.is_active("comms:plc")          # up for 0.5 s only
    m.update("plc", up, 3.5)
    assert not alarms.is_active("comms:plc")
    link = m.to_dict()["plc"]
    assert link == {"up": True, "since": 2.5, "reason": None, "outages": 1}
    lines = [r.getMessage() for r in caplog.records if r.name == "runtime.links"]
    assert lines == ["t=1.000 driver plc: link lost (comms_lost)",
                     "t=3.500 driver plc: link back after 1.500 s (comms_lost)"]


def test_a_modbus_server_gone_raises_comms_and_status_says_it(caplog):
    caplog.set_level(logging.WARNING, "runtime.links")
    server = ServerThread().start()
    port = server.port
    io = dict(inputs=[{"name": "y", "register": 0, "encoding": "float64"}],
              outputs=[{"name": "u", "register": 100, "encoding": "float64", "safe_value": 0.0}])
    run = runtime(lambda clock: ModbusTcpDriver(host="127.0.0.1", port=port, clock=clock,
                                                timeout=0.05, connect_timeout=0.2,
                                                backoff_min=0.02, backoff_max=0.05, **io),
                  period=0.02, config=loop_config(), clock=RealTimeClock(spin_ns=0))
    ex = run.executive

    def scans_until(cond, timeout=10.0):
        t_end = time.monotonic() + timeout
        while not cond():
            assert time.monotonic() < t_end, ex.status()["links"]
            ex.run(scans=1, open_drivers=False)
    try:
        ex.run(scans=5, open_drivers=False)
        assert ex.status()["links"]["io"]["up"] and not ex.alarms.is_active("comms:io")
        server.stop()
        scans_until(lambda: ex.alarms.is_active("comms:io"))
        st = ex.status()
        assert st["links"]["io"]["up"] is False
        assert st["links"]["io"]["reason"] in ("comms_lost", "timeout", "malformed_reply")
        assert st["alarms"]["comms:io"]["active"]
        server.start(port=port)
        scans_until(lambda: not ex.alarms.is_active("comms:io"))
        assert ex.status()["links"]["io"] == {**ex.status()["links"]["io"], "up": True,
                                               "outages": 1, "reason": None}
    finally:
        run.driver.close()
        server.stop()
    lines = [r.getMessage() for r in caplog.records if r.name == "runtime.links"]
    assert len(lines) == 2 and "driver io: link lost (" in lines[0]
    assert "driver io: link back after " in lines[1]
