"""The driver side of configuration: each field kind's ``config_schema`` beside its class, and
the constructors' refusals as :class:`~drivers.base.ConfigKeyError` carrying the path of the
refused key within the section."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from drivers.base import ConfigKeyError, ConfigKeyErrors, DriverContext
from drivers.can import CanDriver
from drivers.canopen import CanopenDriver
from drivers.lockstep import in_lockstep
from drivers.modbus import ModbusRtuDriver, ModbusTcpDriver
from drivers.registry import create_driver, driver_class

DBC = Path(__file__).parent / "data" / "tank.dbc"
CTX = DriverContext(0.1)


@pytest.mark.parametrize("kind", ["modbus_tcp", "modbus_rtu_tcp", "modbus_rtu", "can", "canopen"])
def test_every_field_kind_declares_its_schema_without_kind(kind):
    cls = driver_class(kind)
    schema = cls.config_schema
    assert schema is not None and "kind" not in schema.model_fields
    assert schema.model_config["extra"] == "forbid"
    assert cls.simulated_plant is None          # field drivers simulate no plant


def _built(cls, **kw):
    """The driver of the constructor's keywords; with ``lockstep``, in the lockstep layer."""
    ls = kw.pop("lockstep", None)
    return cls(**kw) if ls is None else in_lockstep(cls, lockstep=ls, **kw)


def path_of(make) -> tuple:
    with pytest.raises(ConfigKeyError) as e:
        make()
    return e.value.path


def test_modbus_refusals_carry_the_key():
    def tcp(**kw):
        return lambda: _built(ModbusTcpDriver, host="127.0.0.1", port=502, **kw)
    assert path_of(tcp(outputs=[{"name": "a", "register": 0, "encoding": "int32"},
                                {"name": "b", "register": 1}])) == ("outputs", 1)
    assert path_of(tcp(inputs=[{"name": "a", "register": 0},
                               {"name": "b", "register": 65535, "encoding": "int32"}])) \
        == ("inputs", 1, "register")
    assert path_of(tcp(outputs=[{"name": "a", "register": 0, "scaling": {
        "type": "linear", "raw": [0, 70000], "eu": [0, 1]}}])) == ("outputs", 0, "scaling")
    assert path_of(tcp(inputs=[{"name": "a", "register": 0, "device_id": 300}])) \
        == ("inputs", 0, "device_id")
    assert path_of(tcp(timeout=0)) == ("timeout",)
    assert path_of(tcp(inputs=[{"name": "y", "register": 4}],
                       lockstep={"tick_register": 10, "ack_register": 4, "period": 0.1})) \
        == ("lockstep", "ack_register")
    assert path_of(tcp(lockstep={"tick_register": 10, "ack_register": 4})) == ("lockstep", "period")
    assert path_of(lambda: ModbusRtuDriver("/dev/null", inputs=[
        {"name": "a", "register": 0}, {"name": "b", "register": 1, "device_id": 250}])) \
        == ("inputs", 1, "device_id")


def test_can_refusals_carry_the_key():
    def can(**kw):
        return lambda: _built(CanDriver, interface="virtual", channel="x", **kw)
    assert path_of(can(dbc=str(DBC), inputs=[{"name": "a", "signal": "Level"},
                                             {"name": "b", "signal": "Nope"}])) \
        == ("inputs", 1, "signal")
    assert path_of(can(dbc=str(DBC), inputs=[{"name": "a", "signal": "Level",
                                              "message": "Nope"}])) == ("inputs", 0, "message")
    assert path_of(can(outputs=[{"name": "a", "id": 0x10, "start": 0, "length": 16,
                                 "float": True}])) == ("outputs", 0, "length")
    assert path_of(can(inputs=[{"name": "a", "id": 0x10, "start": 0, "length": 8, "dlc": 1},
                               {"name": "b", "id": 0x10, "start": 8, "length": 8, "dlc": 2}])) \
        == ("inputs", 1, "dlc")
    assert path_of(can(inputs=[{"name": "a", "id": 0x10, "start": 0, "length": 8}],
                       lockstep={"tick_id": 0x10, "ack_id": 0x11, "period": 0.1})) \
        == ("lockstep", "tick_id")


def test_canopen_refusals_carry_the_key():
    def node(**kw):
        return lambda: CanopenDriver(node_id=5, interface="virtual", **kw)
    assert path_of(node(inputs=[{"name": "a", "channel": 1}, {"name": "b", "channel": 1}])) \
        == ("inputs", 1, "channel")
    assert path_of(node(inputs=[{"name": "a", "channel": 13}])) == ("inputs", 0, "channel")
    assert path_of(node(inputs=[{"name": "a", "channel": 1}],
                        tpdos=[{"number": 1, "channels": [1]},
                               {"number": 2, "cob_id": 0x185, "channels": [2]}])) \
        == ("tpdos", 1, "cob_id")
    assert path_of(node(heartbeat_time=0.5, heartbeat_timeout=0.4)) == ("heartbeat_timeout",)


def test_from_config_checks_lockstep_against_the_scan_period_and_reports_every_error():
    section = {"host": "127.0.0.1", "lockstep": {"tick_register": 10, "ack_register": 4,
                                                 "period": 0.1}}
    assert create_driver("modbus_tcp", section, name="plc", clock=time.monotonic,
                         context=CTX).lockstep.period == 0.1
    with pytest.raises(ConfigKeyError) as e:
        create_driver("modbus_tcp", section, name="plc", clock=time.monotonic,
                      context=DriverContext(0.05))
    assert e.value.path == ("lockstep", "period")
    section = {"interface": "virtual", "channel": "x",
               "lockstep": {"tick_id": 0x900, "ack_id": 0x7F0, "period": 0.2}}
    with pytest.raises(ConfigKeyErrors) as e:
        create_driver("can", section, name="bus", clock=time.monotonic, context=CTX)
    assert [x.path for x in e.value.errors] == [("lockstep", "tick_id"), ("lockstep", "period")]


def test_the_context_resolves_files_of_a_section(tmp_path):
    (tmp_path / "tank.dbc").write_text(DBC.read_text())
    seen = []

    def resolver(path, value):
        seen.append((path, value))
        return tmp_path / value
    section = {"interface": "virtual", "channel": "x", "dbc": "tank.dbc",
               "inputs": [{"name": "a", "signal": "Level"}]}
    d = create_driver("can", section, name="bus", clock=time.monotonic,
                      context=DriverContext(0.1, resolver))
    assert seen == [(("dbc",), "tank.dbc")] and list(d.inputs) == ["a"]
    with pytest.raises(ConfigKeyError) as e:
        create_driver("can", {**section, "dbc": "other.dbc"}, name="bus", clock=time.monotonic,
                      context=DriverContext(0.1, resolver))
    assert e.value.path == ("dbc",) and "does not exist" in e.value.message


def test_grouped_errors_take_a_prefix_and_flatten():
    a, b = ConfigKeyError(("x",), "first"), ConfigKeyError(("y", 0), "second")
    group = ConfigKeyErrors([a, b]).within("lockstep")
    assert [(e.path, e.message) for e in group.errors] == [(("lockstep", "x"), "first"),
                                                           (("lockstep", "y", 0), "second")]
    assert isinstance(group, ValueError) and str(group) == "first; second"
    with pytest.raises(ConfigKeyErrors) as e:
        ConfigKeyError.raise_all([group, ConfigKeyError((), "third")])
    assert len(e.value.errors) == 3
    with pytest.raises(ConfigKeyError) as e:
        ConfigKeyError.raise_all([a])
    assert e.value is a
    ConfigKeyError.raise_all([])
