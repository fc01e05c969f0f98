"""Every driver kind is validated the same way: its own ``config_schema`` with positions, then
a trial driver whose :class:`~drivers.base.ConfigKeyError` places each semantic error at the
key it names. A plug-in kind registered in :data:`drivers.registry.DRIVERS` (the class below)
gets the same treatment with no edit of the validator."""

from __future__ import annotations

import time
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import pytest
from pydantic import Field

from drivers import registry
from drivers.base import (
    AnalogInput, AnalogOutput, ConfigKeyError, Driver, DriverContext, Raw,
)
from drivers.point_config import ConfigModel, Name
from runtime.config import ConfigError, build, load_config

DBC = Path(__file__).resolve().parents[1] / "drivers" / "data" / "tank.dbc"


def write(tmp_path, text, name="c.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def issues(path) -> list[tuple[str, int, int, str]]:
    """``(key path, line, column, message)`` of every issue of ``path``."""
    from runtime.config.loader import format_path
    with pytest.raises(ConfigError) as e:
        load_config(path)
    return [(format_path(i.path), i.mark.line, i.mark.column, i.message) for i in e.value.issues]


def position(text: str, line_has: str, key: str, *, of_key: bool = False) -> tuple[int, int]:
    """1-based line and column of the value of ``key`` (of the key itself with ``of_key``) on
    the first line holding ``line_has``."""
    for n, line in enumerate(text.splitlines(), 1):
        if line_has in line:
            col = line.index(key + ":")
            if not of_key:
                col += len(key) + 1
                while line[col] == " ":
                    col += 1
            return n, col + 1
    raise AssertionError(line_has)


SCAN = "scan:\n  period: 0.1\n"


# ------------------------------------------------------------------ built-in kinds
def test_a_missing_dbc_signal_is_reported_at_its_signal_key(tmp_path):
    text = SCAN + f"""drivers:
  bus:
    kind: can
    interface: virtual
    channel: x
    dbc: {DBC}
    inputs:
      - {{name: level, signal: Level}}
      - {{name: flow, signal: Flw}}
"""
    p = write(tmp_path, text)
    line, col = position(text, "Flw", "signal")
    assert issues(p) == [("drivers.bus.inputs[1].signal", line, col,
                          "CAN point 'flow': no signal 'Flw' in the DBC")]


def test_a_dbc_file_is_resolved_beside_the_file_naming_it(tmp_path):
    (tmp_path / "dev").mkdir()
    (tmp_path / "dev" / "tank.dbc").write_text(DBC.read_text())
    dev = "kind: can\ninterface: virtual\nchannel: x\ndbc: tank.dbc\n" \
          "inputs: [{name: level, signal: Level}]\n"
    write(tmp_path / "dev", dev, "bus.yaml")
    p = write(tmp_path, SCAN + "drivers:\n  bus: !include dev/bus.yaml\n")
    cfg = load_config(p)
    assert cfg.drivers["bus"].inputs == ["level"]
    assert cfg.drivers["bus"].section["dbc"] == "tank.dbc"      # as written; resolved on use
    rt = build(cfg)
    assert rt.drivers["bus"].db.get_message_by_name("TankStatus").frame_id == 256
    # the same name in the main file does not exist there: reported at the key, resolved
    p = write(tmp_path, SCAN + "drivers:\n  bus:\n" + "".join(
        "    " + line + "\n" for line in dev.splitlines()))
    (problem,) = issues(p)
    assert problem[0] == "drivers.bus.dbc"
    assert problem[3] == f"DBC file {str(tmp_path / 'tank.dbc')!r} does not exist"


def test_a_register_past_the_address_space_is_reported_at_its_register_key(tmp_path):
    text = SCAN + """drivers:
  plc:
    kind: modbus_tcp
    host: 127.0.0.1
    inputs:
      - {name: a, register: 0}
      - {name: b, register: 65535, encoding: float32}
"""
    p = write(tmp_path, text)
    line, col = position(text, "65535", "register")
    assert issues(p) == [("drivers.plc.inputs[1].register", line, col,
                          "point 'b': register 65535 + 2 exceeds 65535")]


def test_a_canopen_channel_used_twice_is_reported_at_the_second_channel(tmp_path):
    text = SCAN + """drivers:
  io:
    kind: canopen
    interface: virtual
    node_id: 5
    inputs:
      - {name: a, channel: 1}
      - {name: b, channel: 1}
"""
    p = write(tmp_path, text)
    line, col = position(text, "name: b", "channel")
    assert issues(p) == [("drivers.io.inputs[1].channel", line, col,
                          "CANopen point 'b': channel 1 already used by 'a'")]


def test_a_canopen_eds_lacking_objects_is_reported_at_eds(tmp_path):
    eds = write(tmp_path, "[FileInfo]\nFileName=x.eds\n[DeviceInfo]\nVendorName=x\n"
                          "[MandatoryObjects]\nSupportedObjects=0\n", "x.eds")
    text = SCAN + f"drivers:\n  io:\n    kind: canopen\n    interface: virtual\n    node_id: 5\n" \
                  f"    eds: {eds.name}\n    inputs: [{{name: a, channel: 1}}]\n"
    p = write(tmp_path, text)
    (problem,) = issues(p)
    assert problem[:3] == ("drivers.io.eds", *position(text, "eds:", "eds"))
    assert problem[3] == f"EDS/DCF {eds} lacks objects 0x6401, 0x1801, 0x1A01"


def test_lockstep_errors_of_one_driver_are_all_reported(tmp_path):
    text = SCAN + """drivers:
  bus:
    kind: can
    interface: virtual
    channel: x
    inputs: [{name: y, id: 0x101, start: 0, length: 16}]
    lockstep: {tick_id: 0x800, ack_id: 0x900, period: 0.2}
"""
    p = write(tmp_path, text)
    got = [(k, m) for k, _, _, m in issues(p)]
    assert got == [
        ("drivers.bus.lockstep.tick_id", "must be <= 0x7FF for an 11-bit id (got 0x800); set "
                                         "extended: true for 29-bit ids"),
        ("drivers.bus.lockstep.ack_id", "must be <= 0x7FF for an 11-bit id (got 0x900); set "
                                        "extended: true for 29-bit ids"),
        ("drivers.bus.lockstep.period", "must equal scan.period 0.1 s (a tick advances the "
                                        "simulated plant by one scan; got 0.2 s)"),
    ]


# ------------------------------------------------------------------- a plug-in kind
class ProbePoints(ConfigModel):
    name: Name
    initial: float = 0.0


class ProbeSchema(ConfigModel):
    """The section of the ``probe`` kind: one gain and its points."""

    gain: float = Field(default=1.0, gt=0)
    inputs: list[ProbePoints] = []
    outputs: list[ProbePoints] = []


class ProbeDriver(Driver):
    """A driver known to the validator only through the registry: inputs echo the last
    output times ``gain``."""

    kind = "probe"
    config_schema = ProbeSchema

    def __init__(self, gain: float, inputs: Iterable[str], outputs: Iterable[str], **kw: Any):
        super().__init__([AnalogInput(n) for n in inputs], [AnalogOutput(n) for n in outputs],
                         **kw)
        self.gain = gain
        self.value = 0.0

    @classmethod
    def from_config(cls, section: Mapping[str, Any], *, name: str, clock,
                    context: DriverContext) -> ProbeDriver:
        ins = [p["name"] for p in section.get("inputs", [])]
        for i, p in enumerate(section.get("outputs", [])):
            if p["name"] in ins:
                raise ConfigKeyError(("outputs", i, "name"), f"{p['name']!r} is also an input")
        if section.get("gain", 1.0) * context.scan_period > 10:
            raise ConfigKeyError(("gain",), "gain times scan.period must be <= 10")
        return cls(section.get("gain", 1.0), ins, [p["name"] for p in section.get("outputs", [])],
                   name=name, clock=clock)

    def _read_raw(self, names, budget):
        t = self.clock()
        return {n: Raw(self.gain * self.value, t) for n in names}

    def _write_raw(self, raws, budget):
        self.value = next(iter(raws.values()))
        return {}


class LooseDriver(ProbeDriver):
    """A plug-in without a schema: its section goes to its constructor unchecked."""

    kind = "loose"
    config_schema = None

    @classmethod
    def from_config(cls, section, *, name, clock, context):
        return cls(**section, name=name, clock=clock)


@pytest.fixture
def plugins(monkeypatch):
    monkeypatch.setitem(registry.DRIVERS, "probe", f"{__name__}:ProbeDriver")
    monkeypatch.setitem(registry.DRIVERS, "loose", f"{__name__}:LooseDriver")


PROBE = SCAN + """drivers:
  dev:
    kind: probe
    gain: 2.0
    inputs: [{name: y}]
    outputs: [{name: u}]
loops:
  lic:
    law: pid
    model: {kind: foptd, gain: 2.0, tau: 1.0, dead_time: 0.2}
    tuning: {kc: 0.1, ti: 1.0}
    pv: y
    op: u
"""


def test_a_plugin_kind_is_validated_through_its_own_schema_with_positions(tmp_path, plugins):
    text = PROBE.replace("gain: 2.0\n", "gian: 2.0\n").replace("{name: y}", "{name: y, initial: x}")
    p = write(tmp_path, text)
    assert issues(p) == [
        ("drivers.dev.gian", *position(text, "gian", "gian", of_key=True),
         "unknown key (did you mean 'gain'?)"),
        ("drivers.dev.inputs[0].initial", *position(text, "initial", "initial"),
         "must be a number (got 'x')"),
    ]


def test_a_plugin_kinds_semantic_errors_land_at_their_key(tmp_path, plugins):
    text = PROBE.replace("outputs: [{name: u}]", "outputs: [{name: u}, {name: y}]") \
        .replace("gain: 2.0\n", "gain: 200.0\n")
    p = write(tmp_path, text)
    assert issues(p)[0][:1] == ("drivers.dev.outputs[1].name",)
    p = write(tmp_path, PROBE.replace("gain: 2.0\n", "gain: 200.0\n"))
    assert issues(p) == [("drivers.dev.gain", *position(PROBE, "gain: 2.0", "gain"),
                          "gain times scan.period must be <= 10")]


def test_a_plugin_kinds_points_are_bound_to_loops_and_built(tmp_path, plugins):
    cfg = load_config(write(tmp_path, PROBE))
    spec = cfg.drivers["dev"]
    assert (spec.kind, spec.inputs, spec.outputs) == ("probe", ["y"], ["u"])
    assert spec.section == {"gain": 2.0, "inputs": [{"name": "y"}], "outputs": [{"name": "u"}]}
    rt = build(cfg)
    d = rt.drivers["dev"]
    assert isinstance(d, ProbeDriver) and d.name == "dev" and d.gain == 2.0
    # a loop's pv that names no point of the plug-in is still a cross-reference error
    p = write(tmp_path, PROBE.replace("pv: y", "pv: z"))
    assert [k for k, *_ in issues(p)] == ["loops.lic.pv"]


def test_a_plugin_without_a_schema_gets_its_section_unchecked(tmp_path, plugins):
    text = SCAN + "drivers:\n  dev:\n    kind: loose\n    gain: 3.0\n    inputs: [y]\n" \
                  "    outputs: [u]\n"
    cfg = load_config(write(tmp_path, text))
    assert cfg.drivers["dev"].inputs == ["y"]
    p = write(tmp_path, text.replace("gain: 3.0\n", "gain: 3.0\n    colour: red\n"))
    ((key, _, _, message),) = issues(p)
    assert key == "drivers.dev" and "'colour'" in message      # the constructor's TypeError


def test_create_driver_passes_name_clock_and_context(plugins):
    d = registry.create_driver("probe", {"gain": 4.0, "inputs": [{"name": "y"}]}, name="p",
                               clock=lambda: 12.5, context=DriverContext(1.0))
    assert (d.name, d.gain, list(d.inputs)) == ("p", 4.0, ["y"])
    d.open()
    assert d.read_inputs()["y"].timestamp == 12.5
    with pytest.raises(ConfigKeyError) as e:
        registry.create_driver("probe", {"gain": 4.0}, name="p", clock=time.monotonic,
                               context=DriverContext(5.0))
    assert e.value.path == ("gain",)
