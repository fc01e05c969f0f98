"""The OPC UA server seen by node-opcua, a client that is not asyncua: the browse structure,
reads with their status codes, refused anonymous writes, an authenticated user's writes
through the command path with the status code of each refusal, and a subscription that sees
the applied set point.

One node process runs the whole program (node-opcua takes seconds to load); the tests check
parts of its result against the running executive."""

from __future__ import annotations

import math
import time

import pytest

pytest.importorskip("asyncua")

from tests.interfaces.helpers import running_opcua  # noqa: E402
from tests.interop.node_client import run_node_client  # noqa: E402

pytestmark = pytest.mark.opcua_interop

NS = "nsu=urn:smc-runtime;s="
ALICE = {"name": "alice", "password": "correct horse"}
TAGS = ["PV", "SP", "OP", "Mode", "Quality"]

# (label, node, value, dataType): alice's writes after her SP 1.75, in order
REFUSED = [
    ("sp_high", "tic1.SP", 99.0, "Double"),
    ("sp_nan", "tic1.SP", math.nan, "Double"),
    ("sp_string", "tic1.SP", "high", "String"),
    ("mode_unknown", "tic1.Mode", "turbo", "String"),
    ("op_in_auto", "tic1.OP", 0.5, "Double"),
    ("pv_readonly", "tic1.PV", 1.0, "Double"),
]


def _read(nodes):
    return {"op": "read", "nodes": [NS + n for n in nodes]}


def _write(node, value, data_type="Double"):
    return {"op": "write", "node": NS + node, "value": value, "dataType": data_type}


@pytest.fixture(scope="module")
def interop(tmp_path_factory):
    """Run the program against a live server; (rig, the commands it logged, result)."""
    with running_opcua(tmp_path_factory.mktemp("opcua")) as (r, srv):
        deadline = time.monotonic() + 10
        while r.executive.scans < 5 and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(0.2)                              # a few snapshots published
        before = len(r.executive.command_log)
        program = {
            "endpoint": srv.endpoint,
            "operations": [
                {"op": "browse", "node": NS + "SMCRuntime", "depth": 3},
                _read([f"tic1.{t}" for t in TAGS] + ["Scan.Scans", "tic1.Alarms"]),
                _write("tic1.SP", 2.0),
                {"op": "monitor", "nodes": [NS + "tic1.SP"], "seconds": 1.0, "during": [
                    {"op": "session", "user": ALICE, "operations": [
                        _write("tic1.SP", 1.75),
                        _read(["tic1.SP"]),
                        *[_write(node, v, dt) for _, node, v, dt in REFUSED],
                        _read(["tic1.SP", "tic1.Mode"]),
                    ]}]},
                {"op": "session", "user": {"name": "alice", "password": "wrong"}},
                _read(["tic1.SP"]),
            ],
        }
        result = run_node_client(program)
        yield r, list(r.executive.command_log)[before:], result


def _children(tree, name):
    """The child of a browse tree node with browse name ``name`` (namespace stripped)."""
    found = [c for c in tree["children"] if c["browseName"].split(":", 1)[-1] == name]
    assert len(found) == 1, f"{name} among {[c['browseName'] for c in tree['children']]}"
    return found[0]


def test_session_and_namespace(interop):
    _, _, res = interop
    assert res["session"]["status"] == "Good"
    assert "urn:smc-runtime" in res["namespaces"]


def test_browse_structure(interop):
    _, _, res = interop
    browse = res["results"][0]
    assert "error" not in browse, browse
    root = browse["tree"]
    scan, loops = _children(root, "Scan"), _children(root, "Loops")
    assert scan["nodeClass"] == loops["nodeClass"] == "Object"
    assert loops["typeDefinition"] == "FolderType"
    assert {c["browseName"].split(":")[1] for c in scan["children"]} == {
        "Period", "Time", "Scans", "Overruns", "SkippedPeriods", "WatchdogTrips",
        "MaxLatencyUs", "CommandsLogged"}
    tic1 = _children(loops, "tic1")
    assert tic1["nodeId"].endswith(";s=tic1") and tic1["nodeClass"] == "Object"
    tags = {c["browseName"].split(":")[1]: c for c in tic1["children"]}
    assert set(TAGS) | {"WorkingSP", "Alarms", "Tuning", "TuningJSON"} <= set(tags)
    assert all(tags[t]["nodeClass"] == "Variable" for t in TAGS)
    assert tags["Tuning"]["nodeClass"] == "Object"


def test_reads_and_status_codes(interop):
    r, _, res = interop
    read = res["results"][1]
    assert "error" not in read, read
    v = dict(zip(TAGS + ["Scan.Scans", "Alarms"], read["values"]))
    assert all(x["status"] == "Good" for x in read["values"]), read["values"]
    assert v["SP"]["value"] == 1.0 and v["SP"]["dataType"] == "Double"
    assert v["PV"]["dataType"] == "Double" and math.isfinite(v["PV"]["value"])
    cfg = r.block.config
    assert cfg.op_low <= v["OP"]["value"] <= cfg.op_high
    assert (v["Mode"]["value"], v["Quality"]["value"]) == ("auto", "good")
    assert v["Scan.Scans"]["dataType"] == "UInt64" and v["Scan.Scans"]["value"] > 0
    assert v["Alarms"]["arrayType"] == "Array"


def test_anonymous_write_refused(interop):
    _, log, res = interop
    write = res["results"][2]
    assert write["status"] == "BadUserAccessDenied", write
    anonymous = [e for e in log if e["source"] != "opcua:alice"]
    assert anonymous == []                                  # nothing reached the loop


def test_authenticated_write_applied_and_refusals(interop):
    r, log, res = interop
    alice = res["results"][3]["during"][0]
    assert alice["session"]["status"] == "Good", alice
    ops = alice["results"]
    assert ops[0]["status"] == "Good", ops[0]
    assert ops[1]["values"][0]["value"] == 1.75              # read back after the scan took it
    codes = {label: op.get("status") for (label, *_), op in zip(REFUSED, ops[2:])}
    assert codes == {"sp_high": "BadOutOfRange", "sp_nan": "BadOutOfRange",
                     "sp_string": "BadTypeMismatch", "mode_unknown": "BadOutOfRange",
                     "op_in_auto": "BadInvalidState", "pv_readonly": "BadUserAccessDenied"}
    final = ops[-1]["values"]
    assert (final[0]["value"], final[1]["value"]) == (1.75, "auto")   # no refusal applied
    assert all(e["source"] == "opcua:alice" for e in log)
    applied = [(e["action"], e["value"]) for e in log if e["ok"]]
    assert applied == [("sp", 1.75)]
    refused = {(e["action"], e["value"]) for e in log if not e["ok"]}
    assert {("sp", 99.0), ("mode", "turbo"), ("output", 0.5)} <= refused
    assert r.block.sp_target == 1.75


def test_wrong_password_refused(interop):
    _, _, res = interop
    wrong = res["results"][4]
    assert wrong["session"]["status"] == "BadUserAccessDenied", wrong
    assert wrong["results"] == []
    assert res["results"][5]["values"][0]["value"] == 1.75   # anonymous session still served


def test_subscription_sees_the_applied_set_point(interop):
    _, _, res = interop
    monitor = res["results"][3]
    assert "error" not in monitor, monitor
    values = [c["value"] for c in monitor["changes"]]
    assert all(c["status"] == "Good" for c in monitor["changes"])
    assert values[0] == 1.0 and values[-1] == 1.75 and set(values) == {1.0, 1.75}
