"""One plant grammar for the SPEC and the in-process ``sim`` driver.

The issue's plant ``{gain: 2.5, tau: 30, dead_time: 45}`` (a nameless lags form has no
``tau``) used to be built without its time constant by the SPEC reader; now the SPEC (through
the real ``python -m sim_plant`` and ``smcrt sim-plant``) and a runtime config both refuse it at
the line of ``tau``. A SPEC is read by the runtime's loader (``!include``, positions), and the
same plant gives the same simulation from either file. ``sim-plant`` on an occupied port says
so in one line.
"""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import pytest

from runtime.config import ConfigError, build, load_config
from sim_plant.cli import build_device, load_spec
from tests.config.cli import REPO, run_inprocess

ISSUE_PLANT = "{gain: 2.5, tau: 30, dead_time: 45}"
TAU_MESSAGE = ("unknown key (lags take time_constants: [TAU, ...]; a first-order lag by name is "
               "{name: foptd, gain, tau, dead_time})")


def _spec(tmp_path: Path, plant: str, name: str = "plant.yaml", extra: str = "") -> Path:
    path = tmp_path / name
    path.write_text("description: one plant behind a Modbus map\n"
                    "device:\n"
                    "  dt: 0.1\n"
                    "  channels:\n"
                    f"    - plant: {plant}\n"
                    "      actuator: u\n"
                    "      sensor: y\n"
                    f"{extra}"
                    "modbus:\n"
                    "  inputs: [{name: y, register: 0, encoding: float64}]\n"
                    "  outputs: [{name: u, register: 100, encoding: float64}]\n")
    return path


def _config(tmp_path: Path, plant: str, device_keys: str = "") -> Path:
    path = tmp_path / "runtime.yaml"
    path.write_text("scan: {period: 0.1}\n"
                    "drivers:\n"
                    "  sim1:\n"
                    "    kind: sim\n"
                    f"{device_keys}"
                    "    channels:\n"
                    f"      - plant: {plant}\n"
                    "        actuator: u\n"
                    "        sensor: y\n")
    return path


def _run(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *args], cwd=REPO, capture_output=True, text=True,
                          timeout=timeout)


# ------------------------------------------------------------------- the issue's plant
@pytest.mark.parametrize("command", [["-m", "sim_plant"], ["-m", "runtime.cli.main", "sim-plant"]],
                         ids=["python-m-sim_plant", "smcrt-sim-plant"])
def test_spec_refuses_the_issue_plant_at_the_line_of_tau(tmp_path, command):
    spec = _spec(tmp_path, ISSUE_PLANT)
    r = _run(*command, str(spec), "--modbus", "127.0.0.1:0")
    assert r.returncode == 2 and r.stdout == ""
    col = spec.read_text().splitlines()[4].index("tau") + 1
    assert r.stderr.splitlines() == [
        f"{spec}:5:{col}: device.channels[0].plant.tau: {TAU_MESSAGE}",
        f"sim-plant: {spec}: 1 error(s); nothing was started"]
    assert "Traceback" not in r.stderr


def test_runtime_config_refuses_the_issue_plant_at_the_line_of_tau(tmp_path, capsys):
    cfg = _config(tmp_path, ISSUE_PLANT)
    rc, out, err = run_inprocess(capsys, "validate", str(cfg))
    assert rc == 2 and out == ""
    col = cfg.read_text().splitlines()[5].index("tau") + 1
    assert err.splitlines()[0] == f"{cfg}:6:{col}: drivers.sim1.channels[0].plant.tau: {TAU_MESSAGE}"
    # with the time constant where lags take it, both files are valid
    fixed = "{gain: 2.5, time_constants: [30], dead_time: 45}"
    assert load_config(_config(tmp_path, fixed)).drivers["sim1"].inputs == ["y"]
    assert load_spec(_spec(tmp_path, fixed))["device"]["channels"][0]["plant"]["gain"] == 2.5


# --------------------------------------------------------------------- SPEC positions
def test_a_spec_error_is_at_its_file_line_and_column(tmp_path):
    spec = _spec(tmp_path, "{name: foptd, gain: 1.0, tau: -3}")
    with pytest.raises(ConfigError) as exc:
        load_spec(spec)
    (issue,) = exc.value.issues
    col = spec.read_text().splitlines()[4].index("-3") + 1
    assert str(issue) == f"{spec}:5:{col}: device.channels[0].plant.tau: must be > 0 (s) (got -3)"
    typo = tmp_path / "typo.yaml"
    typo.write_text(spec.read_text().replace("description:", "descripton:")
                    .replace("tau: -3", "tau: 3"))
    with pytest.raises(ConfigError) as exc:
        load_spec(typo)
    assert [str(i) for i in exc.value.issues] == [
        f"{typo}:1:1: descripton: unknown key (did you mean 'description'?)"]


def test_include_in_a_spec(tmp_path):
    """``!include`` works in a SPEC as in a runtime config; an error inside the included file
    names that file."""
    (tmp_path / "plants").mkdir()
    (tmp_path / "plants" / "tank.yaml").write_text("name: foptd\ngain: 2.0\ntau: 30.0\n"
                                                   "dead_time: 4.5\n")
    spec = _spec(tmp_path, "!include plants/tank.yaml")
    device = build_device(load_spec(spec)["device"])
    (ch,) = device.channels
    assert ch.plant.dead_time == 4.5 and ch.plant.den == (30.0, 1.0)
    (tmp_path / "plants" / "tank.yaml").write_text("name: foptd\ngain: 2.0\ntua: 30.0\n")
    with pytest.raises(ConfigError) as exc:
        load_spec(spec)
    (issue,) = exc.value.issues
    assert issue.mark.file.endswith("plants/tank.yaml") and issue.mark.line == 3
    assert issue.message == "unknown key (did you mean 'tau'?)"


# --------------------------------------------------------- same plant, same simulation
PLANT = "{name: mixing_tank, flow: 1.5, temperature: 50}"
MODELS = ("      actuator_model: {low: 0, high: 100, rate: 5}\n"
          "      sensor_model: {tau: 2.0, noise_std: 0.05}\n"
          "      loads: [[3, 2.5]]\n")


def test_in_process_sim_and_spec_give_identical_simulations(tmp_path):
    """The same channel (nonlinear plant, actuator and sensor models, seeded noise, a load
    step) in a SPEC and in a runtime config's sim driver: the two devices, driven by the same
    writes, read the same values bit for bit."""
    spec = _spec(tmp_path, PLANT, extra=MODELS)
    cfg = _config(tmp_path, PLANT, device_keys="    seed: 7\n    dt: 0.05\n")
    cfg.write_text(cfg.read_text() + MODELS.replace("      ", "        "))
    text = spec.read_text().replace("  dt: 0.1\n", "  dt: 0.05\n  seed: 7\n")
    spec.write_text(text)
    served = build_device(load_spec(spec)["device"])
    in_process = build(load_config(cfg)).devices["sim1"].device
    trace = {"served": [], "in_process": []}
    for k in range(1, 200):
        u = 40.0 + 10.0 * ((k // 40) % 2)
        for dev, out in ((served, trace["served"]), (in_process, trace["in_process"])):
            dev.write({"u": u})
            dev.advance_to(k * 0.1)
            out.append(dev.read(["y"])["y"])
    assert trace["served"] == trace["in_process"]
    assert len(set(trace["served"])) > 100           # it moved: noise, steps, the load


# ----------------------------------------------------------------------- busy port
def test_sim_plant_on_a_busy_port_says_so_in_one_line(tmp_path):
    spec = _spec(tmp_path, "eq36")
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        for command in (["-m", "sim_plant"], ["-m", "runtime.cli.main", "sim-plant"]):
            r = _run(*command, str(spec), "--modbus", f"127.0.0.1:{port}")
            assert r.returncode == 2 and r.stdout == ""
            assert r.stderr == f"sim-plant: cannot listen on 127.0.0.1:{port}: address in use\n"


def test_comm_watchdog_keys_are_checked_at_their_line(tmp_path):
    spec = _spec(tmp_path, "eq36")
    spec.write_text(spec.read_text() + "  comm_timeout: 0\n  comm_safe: {v: 0, u: true}\n")
    with pytest.raises(ConfigError) as exc:
        load_spec(spec)
    assert [str(i) for i in exc.value.issues] == [
        f"{spec}:11:17: modbus.comm_timeout: must be a number of seconds > 0 (got 0)",
        f"{spec}:12:18: modbus.comm_safe.v: 'v' is not an output of the driver (outputs: u)",
        f"{spec}:12:24: modbus.comm_safe.u: must be a finite number (got True)"]
    ok = _spec(tmp_path, "eq36", name="ok.yaml")
    ok.write_text(ok.read_text() + "  comm_timeout: 2.5\n  comm_safe: {u: 0}\n")
    assert load_spec(ok)["modbus"]["comm_timeout"] == 2.5
    lockstep = _spec(tmp_path, "eq36", name="ls.yaml")
    lockstep.write_text(lockstep.read_text() + "  comm_timeout: 2.5\n  lockstep: {tick_register: "
                        "104, ack_register: 4, period: 0.1}\n")
    with pytest.raises(ConfigError, match="comm_timeout: is for real time only"):
        load_spec(lockstep)
