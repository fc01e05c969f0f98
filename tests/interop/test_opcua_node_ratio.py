"""The ratio station seen by node-opcua: ``FIC1.Ratio`` and ``FIC1.WildFlow`` AnalogItemType
under the loop, the ratio limits as EURange, a write of the ratio by an operator (Good, then
BadOutOfRange outside the limits, BadNotWritable on WildFlow), on the ratio example."""

from __future__ import annotations

import pytest

pytest.importorskip("asyncua")

from tests.interfaces.test_opcua_ratio import ALICE, ratio_server  # noqa: E402
from tests.interop.node_client import run_node_client  # noqa: E402

pytestmark = pytest.mark.opcua_interop

NS = "nsu=urn:smc-runtime;s="


def _write(node, value):
    return {"op": "write", "node": NS + node, "value": value, "dataType": "Double"}


def test_ratio_through_node_opcua(tmp_path):
    with ratio_server(tmp_path) as (rt, srv):
        out = run_node_client({"endpoint": srv.endpoint, "operations": [
            {"op": "browse", "node": NS + "FIC1", "depth": 1},
            {"op": "read", "nodes": [NS + "FIC1.Ratio.EURange", NS + "FIC1.Ratio"]},
            {"op": "session", "user": {"name": ALICE[0], "password": ALICE[1]}, "operations": [
                _write("FIC1.Ratio", 0.8), _write("FIC1.Ratio", 0.1),
                _write("FIC1.WildFlow", 1.0)]},
        ]})
        log = [(e["action"], e["value"], e["source"], e["ok"])
               for e in rt.executive.command_log if e["action"] == "ratio"]
    kids = {c["browseName"].split(":")[-1]: c for c in out["results"][0]["tree"]["children"]}
    assert kids["Ratio"]["typeDefinition"] == kids["WildFlow"]["typeDefinition"] == \
        "AnalogItemType"
    rng, ratio = (v["value"] for v in out["results"][1]["values"])
    assert (rng["low"], rng["high"]) == (0.2, 1.0) and ratio == 0.5
    ops = out["results"][2]["results"]
    assert [o["status"] for o in ops] == ["Good", "BadOutOfRange", "BadNotWritable"]
    assert log == [("ratio", 0.8, "opcua:alice", True), ("ratio", 0.1, "opcua:alice", False)]
