"""SPEC files name other files (the runtime's config, its DBC, a scenario): each relative path
is read relative to the file that names it, whatever the working directory, as the runtime
reads its own config (sim_plant.cli.load_spec)."""

from __future__ import annotations

from pathlib import Path

import pytest

from sim_plant.cli import load_spec


def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def _runtime_config(root: Path) -> Path:
    """``root/plc/runtime.yaml``: one CAN driver naming ``net/io.dbc`` (relative to itself)."""
    return _write(root / "plc" / "runtime.yaml",
                  "drivers:\n  can0: {kind: can, interface: virtual, channel: x, dbc: net/io.dbc,"
                  " inputs: [], outputs: []}\n")


@pytest.fixture
def elsewhere(tmp_path, monkeypatch):
    """Run from a directory that holds none of the files."""
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    return tmp_path


def test_dbc_of_a_runtime_driver_is_relative_to_the_runtime_config(elsewhere):
    _write(elsewhere / "plc" / "net" / "io.dbc", "VERSION \"\"\n")
    _runtime_config(elsewhere)
    spec = _write(elsewhere / "sim" / "plant.yaml",
                  "device: {dt: 0.1, channels: [{plant: eq36, actuator: u, sensor: y}]}\n"
                  "runtime_config: ../plc/runtime.yaml\n"
                  "scenario: steps.yaml\n"
                  "can: {driver: can0}\n")
    loaded = load_spec(spec)
    assert loaded["can"]["dbc"] == str((elsewhere / "plc" / "net" / "io.dbc").resolve())
    assert Path(loaded["can"]["dbc"]).is_file()
    assert loaded["scenario"] == str((elsewhere / "sim" / "steps.yaml").resolve())


def test_dbc_named_by_the_spec_is_relative_to_the_spec(elsewhere):
    _runtime_config(elsewhere)
    spec = _write(elsewhere / "sim" / "plant.yaml",
                  "device: {dt: 0.1, channels: [{plant: eq36, actuator: u, sensor: y}]}\n"
                  "runtime_config: ../plc/runtime.yaml\n"
                  "can: {driver: can0, dbc: own.dbc}\n")
    assert load_spec(spec)["can"]["dbc"] == str((elsewhere / "sim" / "own.dbc").resolve())
    inline = _write(elsewhere / "sim" / "inline.yaml",
                    "device: {dt: 0.1, channels: [{plant: eq36, actuator: u, sensor: y}]}\n"
                    "can: {interface: virtual, channel: x, dbc: db/b.dbc, inputs: [], outputs: []}\n")
    assert load_spec(inline)["can"]["dbc"] == str((elsewhere / "sim" / "db" / "b.dbc").resolve())


def test_absolute_dbc_and_no_dbc_are_left_as_they_are(elsewhere):
    absolute = str(elsewhere / "x.dbc")
    spec = _write(elsewhere / "sim" / "plant.yaml",
                  "device: {dt: 0.1, channels: [{plant: eq36, actuator: u, sensor: y}]}\n"
                  f"can: {{interface: virtual, channel: x, dbc: '{absolute}', inputs: [], outputs: []}}\n"
                  "modbus: {host: 127.0.0.1, port: 0, inputs: [], outputs: []}\n")
    loaded = load_spec(spec)
    assert loaded["can"]["dbc"] == absolute
    assert "dbc" not in loaded["modbus"]
