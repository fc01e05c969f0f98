"""The OPC UA address space with an asyncua client against a real server: timestamps of the
scan, AnalogItemType with engineering units and ranges, the loop ObjectType, the Mode
enumeration, alarm conditions with Acknowledge, loop methods, BuildInfo, per-session
UserAccessLevel and the status codes of refused writes and history reads."""

from __future__ import annotations

import asyncio
import time
from datetime import datetime, timezone
from importlib import metadata

import pytest

asyncua = pytest.importorskip("asyncua")
from asyncua import ua  # noqa: E402

from runtime.block import AlarmLimits  # noqa: E402
from runtime.opcua_space import eu_information  # noqa: E402
from tests.interfaces.helpers import (loop_config, opcua_session,  # noqa: E402
                                      running_opcua, status_code)

ALICE = ("alice", "correct horse")


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    cfg = loop_config(pv_unit="°C", op_unit="%", pv_range=(0.0, 10.0),
                      alarms=AlarmLimits(deviation=2.0))
    with running_opcua(tmp_path_factory.mktemp("opcua_space"), cfg) as (r, srv):
        yield r, srv


def run(coro):
    return asyncio.run(coro)


_session, _code = opcua_session, status_code


def node(c, ns, nid):
    return c.get_node(ua.NodeId(nid, ns))


async def _wait(pred, tries=300):
    for _ in range(tries):
        if await pred():
            return True
        await asyncio.sleep(0.02)
    return False


def test_values_carry_the_scan_wall_clock_time_as_source_and_server_timestamp(server):
    _, srv = server

    async def go():
        c, ns = await _session(srv)
        async with c:
            before = datetime.now(timezone.utc)
            await asyncio.sleep(0.2)            # a few snapshots later
            t = node(c, ns, "Scan.Time")
            first = await t.read_data_value()
            await _wait(lambda: _changed(t, first.Value.Value))
            dv = await t.read_data_value()
            after = datetime.now(timezone.utc)
            pv = await node(c, ns, "tic1.PV").read_data_value()
            return before, dv, after, pv
    before, dv, after, pv = run(go())
    assert dv.SourceTimestamp is not None and dv.SourceTimestamp == dv.ServerTimestamp
    assert before.replace(tzinfo=None) <= dv.SourceTimestamp.replace(tzinfo=None) <= \
        after.replace(tzinfo=None)
    assert pv.SourceTimestamp is not None and pv.ServerTimestamp == pv.SourceTimestamp


async def _changed(n, old):
    return (await n.read_value()) != old


def test_analog_items_have_engineering_units_and_ranges(server):
    _, srv = server

    async def go():
        c, ns = await _session(srv)
        async with c:
            out = {}
            for tag in ("PV", "SP", "WorkingSP", "OP"):
                n = node(c, ns, f"tic1.{tag}")
                out[tag] = (await n.read_type_definition(),
                            await node(c, ns, f"tic1.{tag}.EngineeringUnits").read_value(),
                            await node(c, ns, f"tic1.{tag}.EURange").read_value(),
                            await n.read_data_type())
            return out
    out = run(go())
    analog = ua.NodeId(ua.ObjectIds.AnalogItemType)
    assert all(t[0] == analog and t[3] == ua.NodeId(ua.ObjectIds.Double) for t in out.values())
    celsius, percent = out["PV"][1], out["OP"][1]
    assert celsius.NamespaceUri == "http://www.opcfoundation.org/UA/units/un/cefact"
    assert celsius.UnitId == (ord("C") << 16) | (ord("E") << 8) | ord("L")      # UNECE CEL
    assert celsius.DisplayName.Text == "°C" and out["SP"][1].UnitId == celsius.UnitId
    assert percent.UnitId == (ord("P") << 8) | ord("1") and percent.DisplayName.Text == "%"
    assert (out["PV"][2].Low, out["PV"][2].High) == (0.0, 10.0)        # the PV point's span
    assert (out["SP"][2].Low, out["SP"][2].High) == (-5.0, 5.0)        # the SP limits
    assert (out["OP"][2].Low, out["OP"][2].High) == (-2.0, 3.0)
    other = eu_information("furlong/fortnight")
    assert other.UnitId == -1 and other.DisplayName.Text == "furlong/fortnight"


def test_every_loop_is_an_instance_of_the_loop_type(server):
    _, srv = server

    async def go():
        c, ns = await _session(srv)
        async with c:
            loop_type = node(c, ns, "SmcLoopType")
            rules = {}
            for child in await loop_type.get_children():
                name = (await child.read_browse_name()).Name
                refs = await child.get_referenced_nodes(ua.ObjectIds.HasModellingRule)
                rules[name] = [r.nodeid for r in refs]
            inst = {(await ch.read_browse_name()).Name
                    for ch in await node(c, ns, "tic1").get_children()}
            return (await node(c, ns, "tic1").read_type_definition(), loop_type.nodeid,
                    await loop_type.read_node_class(), rules, inst)
    typedef, type_id, cls, rules, inst = run(go())
    assert typedef == type_id and cls == ua.NodeClass.ObjectType
    mandatory = ua.NodeId(ua.ObjectIds.ModellingRule_Mandatory)
    assert {"SP", "PV", "OP", "Mode", "Tuning", "SetMode", "Acknowledge"} <= set(rules)
    assert all(r == [mandatory] for r in rules.values()), rules
    assert set(rules) <= inst


def test_mode_is_an_enumeration_written_by_value_or_name(server):
    r, srv = server

    async def go():
        c, ns = await _session(srv, ALICE)
        async with c:
            mode = node(c, ns, "tic1.Mode")
            dtype = c.get_node(await mode.read_data_type())
            strings = await (await dtype.get_child("0:EnumStrings")).read_value()
            supertype = (await dtype.read_browse_name()).Name, \
                [n.nodeid for n in await dtype.get_referenced_nodes(
                    ua.ObjectIds.HasSubtype, ua.BrowseDirection.Inverse)]
            codes = {}
            for label, v, vt in [("manual", 0, ua.VariantType.Int32),
                                 ("auto_by_name", "auto", ua.VariantType.String),
                                 ("out_of_enum", 7, ua.VariantType.Int32),
                                 ("double", 1.0, ua.VariantType.Double)]:
                codes[label] = await _code(mode.write_value(ua.DataValue(ua.Variant(v, vt))))
                if label == "manual":
                    codes["manual_read"] = await mode.read_value()
            return [s.Text for s in strings], supertype, codes
    strings, (name, supers), codes = run(go())
    assert strings == ["manual", "auto", "cascade"] and name == "SmcMode"
    assert supers == [ua.NodeId(ua.ObjectIds.Enumeration)]
    assert codes["manual"] == 0 and codes["manual_read"] == 0
    assert codes["auto_by_name"] == 0 and r.block.mode.value == "auto"
    assert codes["out_of_enum"] == ua.StatusCodes.BadOutOfRange
    assert codes["double"] == ua.StatusCodes.BadTypeMismatch
    log = [e for e in r.executive.command_log if e["source"] == "opcua:alice"]
    assert [e["value"] for e in log[-2:]] == ["manual", "auto"]


class _Events:
    def __init__(self):
        self.events = []

    def event_notification(self, event):
        self.events.append(event)


def test_loop_alarm_is_an_alarm_condition_with_acknowledge(server):
    r, srv = server
    before = len(r.executive.command_log)

    async def go():
        anon, ns = await _session(srv)
        c, _ = await _session(srv, ALICE)
        async with anon, c:
            on_server, on_loop = _Events(), _Events()
            alarm_type = c.get_node(ua.ObjectIds.AlarmConditionType)
            subs = []
            for handler, source in ((on_server, c.nodes.server), (on_loop, node(c, ns, "tic1"))):
                sub = await c.create_subscription(20, handler)
                await sub.subscribe_events(source, alarm_type)
                subs.append(sub)
            notifiers = [n.nodeid for n in await c.nodes.server.get_referenced_nodes(
                ua.ObjectIds.HasNotifier)]
            sp = node(c, ns, "tic1.SP")
            await sp.write_value(ua.DataValue(ua.Variant(4.5, ua.VariantType.Double)))

            def raised(h):
                return [e for e in h.events if e.ConditionName == "deviation"
                        and getattr(e, "ActiveState/Id") is True]

            async def both():
                return bool(raised(on_server)) and bool(raised(on_loop))
            assert await _wait(both), (on_server.events, on_loop.events)
            ev = raised(on_server)[-1]
            cond = node(c, ns, "tic1.Alarm.deviation")
            ack = ua.NodeId(ua.ObjectIds.AcknowledgeableConditionType_Acknowledge)
            args = (ua.Variant(ev.EventId, ua.VariantType.ByteString), ua.LocalizedText("seen"))
            codes = {"anonymous": await _code(anon.get_node(cond.nodeid).call_method(ack, *args)),
                     "wrong_event": await _code(cond.call_method(
                         ack, ua.Variant(b"nope", ua.VariantType.ByteString),
                         ua.LocalizedText(""))),
                     "ack": await _code(cond.call_method(ack, *args))}

            def acked(h):
                return [e for e in h.events if e.ConditionName == "deviation"
                        and getattr(e, "AckedState/Id") is True]

            async def got_ack():
                return bool(acked(on_server))
            assert await _wait(got_ack)
            await sp.write_value(ua.DataValue(ua.Variant(1.0, ua.VariantType.Double)))
            for sub in subs:
                await sub.delete()
            return (ev, acked(on_server)[-1], codes, notifiers, cond.nodeid,
                    await cond.read_type_definition())
    ev, ack_ev, codes, notifiers, cond_id, cond_type = run(go())
    tic1 = ua.NodeId("tic1", ev.SourceNode.NamespaceIndex)
    assert ev.EventType == cond_type == ua.NodeId(ua.ObjectIds.AlarmConditionType)
    assert ev.SourceNode == tic1 and ev.SourceName == "tic1" and tic1 in notifiers
    assert ev.Severity == 500 and "deviation" in ev.Message.Text and "> 2" in ev.Message.Text
    assert ev.Retain is True and getattr(ev, "AckedState/Id") is False
    assert getattr(ev, "NodeId", cond_id) == cond_id         # the ConditionId, if selected
    assert codes["anonymous"] == ua.StatusCodes.BadUserAccessDenied
    assert codes["wrong_event"] == ua.StatusCodes.BadEventIdUnknown
    assert codes["ack"] == 0 and getattr(ack_ev, "AckedState/Id") is True
    acks = [e for e in list(r.executive.command_log)[before:] if e["action"] == "ack"]
    assert [(e["value"], e["source"], e["ok"]) for e in acks] == \
        [("deviation", "opcua:alice", True)]


def test_loop_methods_send_commands_with_the_write_status_codes(server):
    r, srv = server

    async def go():
        anon, ns = await _session(srv)
        c, _ = await _session(srv, ALICE)
        async with anon, c:
            loop = node(c, ns, "tic1")

            async def call(method, *args, client=c):
                obj = client.get_node(loop.nodeid)
                return await _code(obj.call_method(ua.NodeId(f"tic1.{method}", ns), *args))
            d = ua.VariantType.Double
            return {
                "sp": await call("SetSetpoint", ua.Variant(2.0, d)),
                "sp_value": r.block.sp_target,
                "sp_high": await call("SetSetpoint", ua.Variant(99.0, d)),
                "sp_int": await call("SetSetpoint", ua.Variant(2, ua.VariantType.Int32)),
                "op_in_auto": await call("SetOutput", ua.Variant(0.5, d)),
                "manual": await call("SetMode", ua.Variant(0, ua.VariantType.Int32)),
                "op": await call("SetOutput", ua.Variant(0.5, d)),
                "op_value": r.block.manual_op,
                "auto": await call("SetMode", ua.Variant(1, ua.VariantType.Int32)),
                "ack_all": await call("Acknowledge", ua.Variant("", ua.VariantType.String)),
                "back": await call("SetSetpoint", ua.Variant(1.0, d)),
                "anonymous": await call("SetSetpoint", ua.Variant(2.0, d), client=anon),
                "executable": {who: await cl.get_node(ua.NodeId("tic1.SetMode", ns))
                               .read_attribute(ua.AttributeIds.UserExecutable)
                               for who, cl in (("alice", c), ("anonymous", anon))},
            }
    out = run(go())
    assert out["sp"] == 0 and out["sp_value"] == 2.0
    assert out["sp_high"] == ua.StatusCodes.BadOutOfRange
    assert out["sp_int"] == ua.StatusCodes.BadInvalidArgument
    assert out["op_in_auto"] == ua.StatusCodes.BadInvalidState
    assert out["manual"] == out["op"] == out["auto"] == out["ack_all"] == out["back"] == 0
    assert out["op_value"] == 0.5 and r.block.mode.value == "auto"
    assert out["anonymous"] == ua.StatusCodes.BadUserAccessDenied
    assert out["executable"]["alice"].Value.Value is True
    assert out["executable"]["anonymous"].Value.Value is False
    log = [e for e in r.executive.command_log if e["source"] == "opcua:alice"]
    assert [e["action"] for e in log[-5:]] == ["mode", "output", "mode", "ack", "sp"]
    assert log[-2]["value"] is None                      # "" acknowledges every alarm


def test_server_object_names_smc_runtime(server):
    _, srv = server

    async def go():
        c, _ = await _session(srv)
        async with c:
            def get(i):
                return c.get_node(i).read_value()
            return (await get(ua.ObjectIds.Server_ServerArray),
                    await get(ua.ObjectIds.Server_ServerStatus_BuildInfo_ProductName),
                    await get(ua.ObjectIds.Server_ServerStatus_BuildInfo_ManufacturerName),
                    await get(ua.ObjectIds.Server_ServerStatus_BuildInfo_SoftwareVersion),
                    await get(ua.ObjectIds.Server_ServerStatus_BuildInfo_ProductUri),
                    await get(ua.ObjectIds.Server_ServerStatus_BuildInfo_BuildNumber))
    array, product, maker, version, uri, build = run(go())
    assert array == ["urn:smc-runtime:server"]
    assert product == "smc-runtime" and "smc-runtime" in maker and uri == "urn:smc-runtime"
    assert version == metadata.version("smc-runtime") == build


def test_user_access_level_follows_the_session(server):
    _, srv = server

    async def go():
        out = {}
        for who, user in (("anonymous", None), ("alice", ALICE)):
            c, ns = await _session(srv, user)
            async with c:
                for tag in ("SP", "Mode", "OP", "PV"):
                    n = node(c, ns, f"tic1.{tag}")
                    out[who, tag] = (
                        (await n.read_attribute(ua.AttributeIds.AccessLevel)).Value.Value,
                        (await n.read_attribute(ua.AttributeIds.UserAccessLevel)).Value.Value)
        return out
    out = run(go())
    rw = ua.AccessLevel.CurrentRead.mask | ua.AccessLevel.CurrentWrite.mask
    ro = ua.AccessLevel.CurrentRead.mask
    for tag in ("SP", "Mode", "OP"):
        assert out["anonymous", tag] == (rw, ro) and out["alice", tag] == (rw, rw)
    assert out["anonymous", "PV"] == out["alice", "PV"] == (ro, ro)


def test_refused_writes_and_history_reads_have_the_specified_status_codes(server):
    r, srv = server
    before = len(r.executive.command_log)

    async def go():
        c, ns = await _session(srv, ALICE)
        async with c:
            def dv(v, vt):
                return ua.DataValue(ua.Variant(v, vt))
            d = ua.VariantType.Double
            codes = {
                "unknown": await _code(node(c, ns, "tic1.Nope").write_value(dv(1.0, d))),
                "pv": await _code(node(c, ns, "tic1.PV").write_value(dv(1.0, d))),
                "limit": await _code(node(c, ns, "tic1.SPHigh").write_value(dv(9.0, d))),
                "scan": await _code(node(c, ns, "Scan.Period").write_value(dv(1.0, d))),
                "display_name": await _code(node(c, ns, "tic1.SP").write_attribute(
                    ua.AttributeIds.DisplayName,
                    ua.DataValue(ua.Variant(ua.LocalizedText("x"))))),
                "sp_int32": await _code(node(c, ns, "tic1.SP").write_value(
                    dv(2, ua.VariantType.Int32))),
                "sp_float": await _code(node(c, ns, "tic1.SP").write_value(
                    dv(2.0, ua.VariantType.Float))),
                "sp_bool": await _code(node(c, ns, "tic1.SP").write_value(
                    dv(True, ua.VariantType.Boolean))),
            }
            details = ua.ReadRawModifiedDetails(
                IsReadModified=False, StartTime=datetime.fromtimestamp(time.time() - 60,
                                                                       timezone.utc),
                EndTime=datetime.now(timezone.utc), NumValuesPerNode=10)
            params = ua.HistoryReadParameters(
                HistoryReadDetails=details, TimestampsToReturn_=ua.TimestampsToReturn.Both,
                NodesToRead=[ua.HistoryReadValueId(NodeId_=ua.NodeId("tic1.PV", ns)),
                             ua.HistoryReadValueId(NodeId_=ua.NodeId("tic1.Nope", ns))])
            results = await c.uaclient.history_read(params)
            return codes, [res.StatusCode.value for res in results]
    codes, history = run(go())
    assert codes["unknown"] == ua.StatusCodes.BadNodeIdUnknown
    assert codes["pv"] == codes["limit"] == codes["scan"] == ua.StatusCodes.BadNotWritable
    assert codes["display_name"] == ua.StatusCodes.BadNotWritable
    assert codes["sp_int32"] == codes["sp_float"] == codes["sp_bool"] == \
        ua.StatusCodes.BadTypeMismatch
    assert history == [ua.StatusCodes.BadHistoryOperationUnsupported,
                       ua.StatusCodes.BadNodeIdUnknown]
    assert len(r.executive.command_log) == before         # nothing reached the loop


def test_a_write_is_answered_once_the_address_space_shows_it(tmp_path, monkeypatch):
    """The answer to a write waits until the snapshot of the scan that applied it is in the
    address space: a client that reads back right after Good sees its value, even when
    serving a snapshot is slow (here 0.3 s)."""
    from runtime.opcua_server import OpcUaServer

    slow = OpcUaServer._apply

    async def slow_apply(self, snap):
        await asyncio.sleep(0.3)
        await slow(self, snap)

    monkeypatch.setattr(OpcUaServer, "_apply", slow_apply)
    with running_opcua(tmp_path) as (_r, srv):
        async def go():
            c, ns = await _session(srv, ALICE)
            async with c:
                sp = node(c, ns, "tic1.SP")
                seen = []
                for v in (1.25, 1.5):
                    await sp.write_value(ua.DataValue(ua.Variant(v, ua.VariantType.Double)))
                    seen.append(await sp.read_value())
                return seen
        assert run(go()) == [1.25, 1.5]
