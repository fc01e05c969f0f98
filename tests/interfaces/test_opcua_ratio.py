"""The ratio station on OPC UA, with an asyncua client against a real server: ``Ratio``
(AnalogItemType, EURange the ratio limits, written by an operator through the command path as
SP is, refusals with the same status codes) and ``WildFlow`` (read-only), on the runtime of
config/examples/ratio.yaml built on the real-time clock."""

from __future__ import annotations

import asyncio
import contextlib
import threading
from pathlib import Path

import pytest

asyncua = pytest.importorskip("asyncua")
from asyncua import ua  # noqa: E402

from runtime.scan import Command  # noqa: E402
from tests.interfaces.helpers import (free_port, opcua_session, scan_link,  # noqa: E402
                                      status_code)

ALICE = ("alice", "correct horse")
EXAMPLE = Path(__file__).resolve().parents[2] / "config" / "examples" / "ratio.yaml"


@contextlib.contextmanager
def ratio_server(directory: Path):
    """The ratio example (scan 0.05 s, FIC1 starting in CASCADE) running in a thread, with an
    OPC UA server on 127.0.0.1 (alice may write); yields (runtime, server)."""
    from runtime.clock import RealTimeClock
    from runtime.config import build, load_config
    from runtime.opcua_server import OpcUaServer, PasswordFile

    # the server shares this process's GIL with the scan (in production it has a process of
    # its own): its start-up and collections of its objects can hold a scan for longer than
    # the default watchdog (10 periods) on a loaded machine, and a trip would put FIC1 in
    # MANUAL under the tests' feet (tests/interfaces/helpers.py running_rig, the same reason)
    cfg = load_config(EXAMPLE, overrides=["scan.period=0.05", "scan.watchdog_factor=1000",
                                          "loops.FIC1.initial_mode=cascade"])
    rt = build(cfg, clock=RealTimeClock(), use_retain=False, use_config_trend=False,
               use_journal=False)
    users = directory / "users"
    PasswordFile.set_entry(users, *ALICE)
    th = threading.Thread(target=lambda: rt.executive.run(), daemon=True)
    th.start()
    srv = OpcUaServer(scan_link(rt.executive, 0.05), host="127.0.0.1", port=free_port(),
                      users=users)
    srv.start()
    try:
        yield rt, srv
    finally:
        srv.stop()
        rt.executive.stop()
        th.join(10)


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with ratio_server(tmp_path_factory.mktemp("opcua_ratio")) as pair:
        yield pair


def test_ratio_and_wild_flow_are_analog_items_with_the_ratio_limits(server):
    rt, srv = server

    async def go():
        c, ns = await opcua_session(srv)
        async with c:
            r, w = (c.get_node(ua.NodeId(f"FIC1.{t}", ns)) for t in ("Ratio", "WildFlow"))
            for _ in range(100):                    # the first snapshot with values
                v = await w.read_value()
                if v == v and v > 0:
                    break
                await asyncio.sleep(0.05)
            return {
                "types": [await n.read_type_definition() for n in (r, w)],
                "range": await c.get_node(ua.NodeId("FIC1.Ratio.EURange", ns)).read_value(),
                "ratio": await r.read_value(), "wild": await w.read_data_value(),
                "access": [await n.read_attribute(ua.AttributeIds.AccessLevel) for n in (r, w)],
                "fic2": await status_code(c.get_node(ua.NodeId("FIC2.Ratio", ns)).read_value()),
            }
    out = asyncio.run(go())
    analog = ua.NodeId(ua.ObjectIds.AnalogItemType)
    assert out["types"] == [analog, analog]
    assert (out["range"].Low, out["range"].High) == (0.2, 1.0)      # ratio: {limits: [0.2, 1]}
    assert out["ratio"] == 0.5                                      # the configured initial
    assert out["wild"].Value.Value == pytest.approx(40.0, abs=0.5)  # FW at rest
    assert out["wild"].StatusCode.is_good()
    write = ua.AccessLevel.CurrentWrite.mask
    assert out["access"][0].Value.Value & write and not out["access"][1].Value.Value & write
    assert out["fic2"] == ua.StatusCodes.BadNodeIdUnknown          # no ratio station there


def test_an_operator_sets_the_ratio_and_refusals_carry_the_sp_codes(server):
    rt, srv = server
    fic1 = rt.blocks["FIC1"]

    async def go():
        c, ns = await opcua_session(srv, ALICE)
        async with c:
            r = c.get_node(ua.NodeId("FIC1.Ratio", ns))
            w = c.get_node(ua.NodeId("FIC1.WildFlow", ns))
            codes = {
                "ok": await status_code(r.write_value(ua.Variant(0.6, ua.VariantType.Double))),
                "range": await status_code(r.write_value(ua.Variant(1.5, ua.VariantType.Double))),
                "type": await status_code(r.write_value(ua.Variant("0.7", ua.VariantType.String))),
                "wild": await status_code(w.write_value(ua.Variant(10.0, ua.VariantType.Double))),
            }
            for _ in range(100):                    # the next snapshot shows it
                if await r.read_value() == 0.6:
                    break
                await asyncio.sleep(0.05)
            codes["read"] = await r.read_value()
            rt.executive.submit(Command("FIC1", "mode", "auto", source="test")).done.wait(5)
            codes["state"] = await status_code(r.write_value(ua.Variant(0.4, ua.VariantType.Double)))
        anon, ns = await opcua_session(srv)
        async with anon:
            codes["anonymous"] = await status_code(anon.get_node(ua.NodeId("FIC1.Ratio", ns))
                                             .write_value(ua.Variant(0.4, ua.VariantType.Double)))
        return codes
    codes = asyncio.run(go())
    assert codes["ok"] == 0 and codes["read"] == 0.6
    assert codes["range"] == ua.StatusCodes.BadOutOfRange
    assert codes["type"] == ua.StatusCodes.BadTypeMismatch
    assert codes["wild"] == ua.StatusCodes.BadNotWritable
    assert codes["state"] == ua.StatusCodes.BadInvalidState           # AUTO: ratio follows SP
    assert codes["anonymous"] == ua.StatusCodes.BadUserAccessDenied
    log = [e for e in rt.executive.command_log if e["action"] == "ratio"]
    assert [e["source"] for e in log if e["ok"]] == ["opcua:alice"]
    assert fic1.mode.value == "auto"


def test_a_bad_wild_flow_shows_on_wild_flow_as_bad_sensor_failure(tmp_path):
    """The wild flow's transmitter returns NaN (a scenario fault on FW, now + 0.5 s): WildFlow
    carries BadSensorFailure while the ratio keeps its value."""
    from runtime.scenario_format import scenario_from_data

    with ratio_server(tmp_path) as (rt, srv):
        async def go():
            c, ns = await opcua_session(srv)
            async with c:
                w = c.get_node(ua.NodeId("FIC1.WildFlow", ns))
                at = rt.executive.k * rt.executive.period + 0.5
                scenario_from_data({"events": [{"at": at, "sensor": "FW", "fault": "nan"}]}
                                   ).apply(rt.devices["plant"].device)
                for _ in range(200):
                    dv = await w.read_data_value(raise_on_bad_status=False)
                    if not dv.StatusCode.is_good():
                        break
                    await asyncio.sleep(0.05)
                return dv, await c.get_node(ua.NodeId("FIC1.Ratio", ns)).read_data_value()
        wild, ratio = asyncio.run(go())
    assert wild.StatusCode.value == ua.StatusCodes.BadSensorFailure
    assert ratio.StatusCode.is_good() and ratio.Value.Value == 0.5
