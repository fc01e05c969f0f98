"""The node-opcua harness itself: a malformed program and an unreachable server are reported,
not crashed on or hung on."""

from __future__ import annotations

import pytest

from tests.interfaces.helpers import free_port
from tests.interop.node_client import NodeClientError, run_node_client

pytestmark = pytest.mark.opcua_interop


def test_malformed_program_is_refused_before_connecting():
    endpoint = f"opc.tcp://127.0.0.1:{free_port()}/smc-runtime/"      # nothing listens there
    with pytest.raises(NodeClientError) as exc:
        run_node_client({"endpoint": endpoint, "operations": [
            {"op": "read", "nodes": ["i=2255"]},
            {"op": "session", "operations": [{"op": "frobnicate"}]}]})
    message = str(exc.value)
    assert "status 2" in message and "--- node stderr ---" in message
    assert 'operations[1].operations[0]: unknown operation "frobnicate"' in message


def test_unreachable_server_is_a_connect_error():
    endpoint = f"opc.tcp://127.0.0.1:{free_port()}/smc-runtime/"
    result = run_node_client({"endpoint": endpoint, "timeout": 5,
                              "operations": [{"op": "read", "nodes": ["i=2255"]}]}, timeout=60)
    assert result["results"] == [] and result["connect"]["error"]
