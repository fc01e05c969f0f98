"""The fault catalogue (``smcrt faults``, :mod:`sim_plant.fault_catalogue`): the shipped
catalogue passes over the real drivers (Modbus TCP to the simulator's server, CAN on a virtual
bus); a catalogue whose expectations are wrong fails, with the reason; a catalogue that does not
parse is refused at its line."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from runtime.config.loader import ConfigError
from sim_plant.fault_catalogue import load_catalogue, run_catalogue

EXAMPLES = Path(__file__).resolve().parents[2] / "config" / "examples"
SHIPPED = EXAMPLES / "fault-catalogue.faults.yaml"

#: the faults issue 14 lists, as (transport or sensor side, fault kind) in the shipped file
REQUIRED = {("modbus", "server_down"), ("modbus", "frames_stop"), ("modbus", "frames_delay"),
            ("modbus", "malformed"), ("can", "frames_stop"), ("can", "wrong_dlc"),
            ("can", "remote_frames"), ("can", "bus_off"), ("modbus", "current"),
            ("can", "current"), ("modbus", "transmitter_fail"), ("can", "transmitter_fail")}


def _catalogue(tmp_path: Path, faults: str, settle: float = 3.0, gap: float = 4.0) -> Path:
    p = tmp_path / "c.faults.yaml"
    p.write_text(
        f"runtime_config: {EXAMPLES / 'fault-catalogue.yaml'}\n"
        f"plants:\n  modbus: {EXAMPLES / 'fault-catalogue.modbus.plant.yaml'}\n"
        f"  can: {EXAMPLES / 'fault-catalogue.can.plant.yaml'}\n"
        f"settle: {settle}\ngap: {gap}\nundisturbed: {{TIC1: 2.0, FIC2: 1.0}}\n"
        f"faults:\n{faults}")
    return p


def test_the_shipped_catalogue_covers_every_fault_of_the_issue():
    cat = load_catalogue(SHIPPED)
    kinds = {(f.transport, f.event["fault"]) for f in cat.faults}
    assert REQUIRED <= kinds
    assert {f.expect.loop for f in cat.faults} == {"TIC1", "FIC2"}


@pytest.mark.slow
def test_the_shipped_catalogue_passes():
    """Every fault of the shipped catalogue, in real time (about two minutes), through the
    command line: each row passes, and the JSON says what the table says."""
    out = subprocess.run([sys.executable, "-m", "runtime.cli.main", "faults", str(SHIPPED),
                          "--json"], capture_output=True, text=True, timeout=600)
    results = json.loads(out.stdout)
    failed = {r["name"]: r["failures"] for r in results if not r["passed"]}
    assert out.returncode == 0 and not failed, (failed, out.stderr[-3000:])
    by = {r["name"]: r for r in results}
    assert by["server killed"]["alarms"] == ["bad_pv (high)", "comms:plc (high)", "fallback (high)"]
    assert by["remote frames (RTR)"]["qualities"] == [] and by["remote frames (RTR)"]["alarms"] == []
    assert by["link blip shorter than bad_pv_delay"]["action"] == "none"
    assert all(r["others"] == "ok" for r in results)


def test_wrong_expectations_fail_with_their_reason(tmp_path):
    """A server outage expected to pass unnoticed, and a hung server expected on the other
    loop: both rows fail, saying what happened instead; the command exits 1."""
    path = _catalogue(tmp_path, """\
  - name: outage unnoticed
    event: {transport: modbus, fault: server_down, duration: 1.5}
    expect: {loop: TIC1, recovery: 0.5}
  - name: hung, blamed on FIC2
    event: {transport: modbus, fault: frames_stop, duration: 1.5}
    expect: {loop: FIC2}
""")
    results = run_catalogue(load_catalogue(path))
    a, b = results
    assert not a.passed and not b.passed
    assert "PV quality ['bad'], expected ['good only']" in a.failures
    assert "action hold, expected none" in a.failures
    assert any(f.startswith("alarms ['bad_pv', 'comms:plc', 'fallback'], expected none")
               for f in a.failures)
    assert any(f.startswith("recovery ") and f.endswith("> 0.5 s") for f in a.failures)
    assert b.loop == "FIC2" and b.qualities == [] and b.action == "none"
    assert b.others.startswith("TIC1 PV bad") and "TIC1 fallback" in b.others
    out = subprocess.run([sys.executable, "-m", "runtime.cli.main", "faults", str(path),
                          "--only", "outage unnoticed"], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 1
    assert "FAIL: PV quality ['bad']" in out.stdout
    assert "faults: 0 of 1 passed; FAILED: outage unnoticed" in out.stderr


@pytest.mark.parametrize("faults, message", [
    ("  - {name: x, event: {transport: modbus, fault: server_down, duration: 1}, "
     "expect: {loop: TIC1, acton: hold}}",
     "faults[0].expect.acton: unknown key (did you mean 'action'?)"),
    ("  - {name: x, event: {at: 3, transport: modbus, fault: server_down, duration: 1}, "
     "expect: {loop: TIC1}}",
     "faults[0].event.at: a catalogue event has no 'at': the runner times it"),
    ("  - {name: x, event: {sensor: TT9, fault: nan, duration: 1}, expect: {loop: TIC1}}",
     "'TT9' is not served by a plant of this catalogue"),
    ("  - {name: x, event: {transport: modbus, fault: server_down}, expect: {loop: TIC1}}",
     "needs a duration (s)"),
    ("  - {name: x, event: {transport: can, fault: malformed, duration: 1}, expect: {loop: FIC2}}",
     "fault 'malformed' is a modbus fault"),
    ("  - {name: x, event: {transport: can, fault: bus_off, duration: 1}, expect: {loop: FIC3}}",
     "faults[0].expect.loop: 'FIC3' is not a loop of fault-catalogue.yaml (FIC2, TIC1)"),
    ("  - {name: x, event: {transport: can, fault: bus_off, duration: 1}, "
     "expect: {loop: FIC2, quality: [bad], reason: [bus_of]}}",
     "faults[0].expect.reason[0]: unknown reason 'bus_of' (did you mean 'bus_off'?)"),
])
def test_a_catalogue_that_does_not_parse_is_refused_at_its_line(tmp_path, faults, message):
    path = _catalogue(tmp_path, faults + "\n")
    with pytest.raises(ConfigError) as exc:
        load_catalogue(path)
    text = str(exc.value)
    assert message in text and f"{path}:9:" in text


def test_only_keeps_the_named_faults_and_retimes_them():
    cat = load_catalogue(SHIPPED, ["wrong DLC", "server killed"])
    assert [f.name for f in cat.faults] == ["server killed", "wrong DLC"]
    assert [f.at for f in cat.faults] == [10.0, 17.0]
    with pytest.raises(ValueError, match="no fault named 'nope'"):
        load_catalogue(SHIPPED, ["nope"])
