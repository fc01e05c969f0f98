"""The typed address space seen by node-opcua: the loop ObjectType and AnalogItemType
children, engineering units and ranges, source/server timestamps of the scan, the Mode
enumeration, per-session UserAccessLevel, a method call with its refusals, and an alarm as
an AlarmConditionType event on the Server object, acknowledged through the condition's
Acknowledge method.

Two node programs run against one server: the first raises the alarm (and reads the
EventId), the second acknowledges that event."""

from __future__ import annotations

import time
from datetime import datetime, timezone

import pytest

pytest.importorskip("asyncua")

from runtime.block import AlarmLimits  # noqa: E402
from tests.interfaces.helpers import loop_config, running_opcua  # noqa: E402
from tests.interop.node_client import run_node_client  # noqa: E402

pytestmark = pytest.mark.opcua_interop

NS = "nsu=urn:smc-runtime;s="
ALICE = {"name": "alice", "password": "correct horse"}
EVENT_FIELDS = ["EventId", "EventType", "SourceName", "Severity", "Message", "ConditionName",
                "Retain", "ActiveState.Id", "AckedState.Id"]
ACKNOWLEDGE = "i=9111"          # AcknowledgeableConditionType.Acknowledge


def _call(method, data_type, value, obj="tic1"):
    return {"op": "call", "object": NS + obj, "method": NS + f"tic1.{method}",
            "inputs": [{"dataType": data_type, "value": value}]}


def _write(node, value, data_type):
    return {"op": "write", "node": NS + node, "value": value, "dataType": data_type}


@pytest.fixture(scope="module")
def interop(tmp_path_factory):
    cfg = loop_config(pv_unit="°C", op_unit="%", pv_range=(0.0, 10.0),
                      alarms=AlarmLimits(deviation=1.0))
    with running_opcua(tmp_path_factory.mktemp("opcua"), cfg) as (r, srv):
        deadline = time.monotonic() + 10
        while r.executive.scans < 5 and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(0.2)
        before = len(r.executive.command_log)
        t0 = datetime.now(timezone.utc)
        first = run_node_client({"endpoint": srv.endpoint, "operations": [
            {"op": "browse", "node": NS + "Loops", "depth": 2},
            {"op": "read", "nodes": [NS + "tic1.PV", NS + "Scan.Time"]},
            {"op": "read", "nodes": [NS + f"tic1.{t}.{p}" for t in ("PV", "SP", "OP")
                                     for p in ("EngineeringUnits", "EURange")]},
            {"op": "read", "nodes": [NS + "tic1.SP", NS + "tic1.PV"],
             "attribute": "UserAccessLevel"},
            {"op": "read", "nodes": [NS + "tic1.Mode"], "attribute": "DataType"},
            _call("SetSetpoint", "Double", 2.0),
            {"op": "events", "node": "i=2253", "seconds": 3.0, "fields": EVENT_FIELDS,
             "during": [{"op": "session", "user": ALICE, "operations": [
                 {"op": "read", "nodes": [NS + "tic1.SP"], "attribute": "UserAccessLevel"},
                 _call("SetSetpoint", "Double", 99.0),
                 _call("SetSetpoint", "Int32", 2),
                 _call("SetMode", "Int32", 0),
                 _write("tic1.Mode", 1, "Int32"),
                 _write("tic1.SP", 2, "Int32"),
                 _write("tic1.Nope", 1.0, "Double"),
                 # the output's limit (3) keeps PV below 4: the deviation alarm stays active
                 _call("SetSetpoint", "Double", 5.0),
             ]}]},
        ]})
        t1 = datetime.now(timezone.utc)
        raised = [e for e in first["results"][6]["events"]
                  if e["ConditionName"] == "deviation" and e["ActiveState.Id"] is True]
        event_id = raised[-1]["EventId"] if raised else None
        second = run_node_client({"endpoint": srv.endpoint, "user": ALICE, "operations": [
            {"op": "events", "node": "i=2253", "seconds": 2.0, "fields": EVENT_FIELDS,
             "during": [
                 {"op": "call", "object": NS + "tic1.Alarm.deviation", "method": ACKNOWLEDGE,
                  "inputs": [{"dataType": "ByteString", "value": event_id or ""},
                             {"dataType": "LocalizedText", "value": "seen"}]},
                 _call("SetSetpoint", "Double", 1.0)]},
        ]})
        yield r, list(r.executive.command_log)[before:], first, second, (t0, t1), raised


def _child(tree, name):
    found = [c for c in tree["children"] if c["browseName"].split(":", 1)[-1] == name]
    assert len(found) == 1, [c["browseName"] for c in tree["children"]]
    return found[0]


def test_loop_type_and_analog_items(interop):
    _, _, first, *_ = interop
    browse = first["results"][0]
    assert "error" not in browse, browse
    tic1 = _child(browse["tree"], "tic1")
    assert tic1["typeDefinition"].endswith("s=SmcLoopType"), tic1["typeDefinition"]
    for tag in ("PV", "SP", "WorkingSP", "OP"):
        assert _child(tic1, tag)["typeDefinition"] == "AnalogItemType"
    assert {"SetMode", "SetSetpoint", "SetOutput", "Acknowledge"} <= {
        c["browseName"].split(":")[-1] for c in tic1["children"]}


def test_engineering_units_ranges_and_timestamps(interop):
    _, _, first, _, (t0, t1), _ = interop
    values = first["results"][1]["values"]
    for v in values:
        assert v["sourceTimestamp"] is not None and v["sourceTimestamp"] == v["serverTimestamp"]
        ts = datetime.fromisoformat(v["sourceTimestamp"].replace("Z", "+00:00"))
        assert ts <= t1
    ts = datetime.fromisoformat(values[1]["sourceTimestamp"].replace("Z", "+00:00"))
    assert ts >= t0.replace(microsecond=0) - (t1 - t0)    # Scan.Time changes every snapshot
    eu = first["results"][2]["values"]
    assert all(v["status"] == "Good" for v in eu), eu
    pv_eu, pv_range, sp_eu, sp_range, op_eu, op_range = (v["value"] for v in eu)
    assert pv_eu["unitId"] == 4408652 and pv_eu["displayName"]["text"] == "°C"   # UNECE CEL
    assert sp_eu["unitId"] == 4408652
    assert op_eu["unitId"] == 20529 and op_eu["displayName"]["text"] == "%"       # UNECE P1
    assert (pv_range["low"], pv_range["high"]) == (0.0, 10.0)
    assert (sp_range["low"], sp_range["high"]) == (-5.0, 5.0)
    assert (op_range["low"], op_range["high"]) == (-2.0, 3.0)


def test_user_access_level_and_mode_enumeration(interop):
    _, _, first, *_ = interop
    anon = [v["value"] for v in first["results"][3]["values"]]
    assert anon == [1, 1]                             # anonymous: CurrentRead only
    alice = first["results"][6]["during"][0]["results"][0]["values"][0]["value"]
    assert alice == 3                                  # CurrentRead | CurrentWrite
    dtype = first["results"][4]["values"][0]["value"]
    assert dtype.endswith("s=SmcMode"), dtype


def test_methods_and_write_status_codes(interop):
    r, log, first, *_ = interop
    assert first["results"][5]["status"] == "BadUserAccessDenied"      # anonymous call
    ops = first["results"][6]["during"][0]["results"]
    assert ops[1]["status"] == "BadOutOfRange"
    assert ops[2]["status"] == "BadInvalidArgument"
    assert ops[2]["inputArgumentResults"] == ["BadTypeMismatch"]
    assert ops[3]["status"] == ops[4]["status"] == "Good"             # SetMode 0, Mode := 1
    assert ops[5]["status"] == "BadTypeMismatch"                       # Int32 on a Double
    assert ops[6]["status"] == "BadNodeIdUnknown"
    assert ops[7]["status"] == "Good"
    applied = [(e["action"], e["value"], e["source"]) for e in log if e["ok"]]
    assert applied[:3] == [("mode", "manual", "opcua:alice"), ("mode", "auto", "opcua:alice"),
                           ("sp", 5.0, "opcua:alice")]


def test_alarm_event_and_acknowledge(interop):
    r, log, _, second, _, raised = interop
    assert raised, "no deviation alarm event on the Server object"
    ev = raised[-1]
    assert ev["EventType"] == "ns=0;i=2915" and ev["SourceName"] == "tic1"  # AlarmConditionType
    assert ev["Severity"] == 500 and ev["Retain"] is True and ev["AckedState.Id"] is False
    assert "deviation" in ev["Message"]["text"]
    during = second["results"][0]["during"]
    assert during[0]["status"] == "Good", during[0]
    acked = [e for e in second["results"][0]["events"]
             if e["ConditionName"] == "deviation" and e["AckedState.Id"] is True]
    assert acked, second["results"][0]["events"]
    acks = [(e["value"], e["source"], e["ok"]) for e in log if e["action"] == "ack"]
    assert acks == [("deviation", "opcua:alice", True)]
