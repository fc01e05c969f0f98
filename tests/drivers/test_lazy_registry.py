"""The one plug-in lookup (drivers/lazy_registry.py) as the driver table uses it: built-ins in
table order then entry points sorted, a plug-in never replacing a built-in, a kind that cannot
be loaded or is no Driver refused naming the kind; the laws and interfaces tables are tested
through their own modules (tests/test_laws_registry.py, tests/interfaces/test_registry.py)."""

from __future__ import annotations

import pytest

from drivers.base import DriverInitializationError
from drivers.lazy_registry import LazyRegistry, load_target
from drivers.registry import DRIVERS, ENTRY_POINT_GROUP, driver_class, known_kinds
from sim_plant.driver import SimDriver


def _entry_points(tmp_path, monkeypatch, group: str, lines: str) -> None:
    dist = tmp_path / "site" / "probe_plugin-1.0.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: probe-plugin\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text(f"[{group}]\n{lines}")
    monkeypatch.syspath_prepend(str(tmp_path / "site"))


def test_a_driver_registered_through_an_entry_point(tmp_path, monkeypatch):
    _entry_points(tmp_path, monkeypatch, ENTRY_POINT_GROUP,
                  "zz_probe = sim_plant.driver:SimDriver\naa_probe = sim_plant.driver:SimDriver\n"
                  "sim = drivers.base:Driver\n")
    assert known_kinds() == list(DRIVERS) + ["aa_probe", "zz_probe"]
    assert driver_class("zz_probe") is SimDriver
    assert driver_class("sim") is SimDriver          # the built-in wins over the plug-in


def test_an_unknown_unloadable_or_wrong_driver_kind_is_refused_by_name(monkeypatch):
    with pytest.raises(ValueError, match="unknown driver kind 'nope'; known: modbus_tcp, "):
        driver_class("nope")
    monkeypatch.setitem(DRIVERS, "broken", "drivers.no_such_module:X")
    with pytest.raises(DriverInitializationError,
                       match="driver kind 'broken': cannot load drivers.no_such_module:X: "):
        driver_class("broken")
    monkeypatch.setitem(DRIVERS, "nodriver", "drivers.quality:Quality")
    with pytest.raises(DriverInitializationError,
                       match="driver kind 'nodriver': drivers.quality:Quality is not a Driver"):
        driver_class("nodriver")


def test_the_table_is_read_live_and_a_target_names_module_and_attribute(monkeypatch):
    table = {"a": "drivers.quality:Quality"}
    reg = LazyRegistry("thing", table, "smc_runtime.no_such_group")
    assert reg.known() == ["a"]
    table["b"] = "drivers.lazy_registry:load_target"
    assert reg.known() == ["a", "b"] and load_target(reg.target("b")) is load_target
    with pytest.raises(ValueError, match="unknown thing 'c'; known: a, b"):
        reg.target("c")
    with pytest.raises(AttributeError):
        load_target("drivers.quality:NoSuchName")
