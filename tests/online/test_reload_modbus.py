"""A reload over a real Modbus TCP link: ``smcrt sim-plant`` serves paper case 4.1 (lockstep),
``smcrt run`` runs config/examples/modbus-sil.yaml with the simulator's port given by
``--set``; a reload of an edited tuning and OP limit applies online, the ``--set`` override is
not seen as a change (the reload applies the run's overrides), and the link is not touched."""

from __future__ import annotations

import json
import shutil
import time

from tests.online.test_reload import Running
from tests.sil_wire.rig import ROOT, SimProcess

EXAMPLES = ROOT / "config" / "examples"


def test_reload_over_modbus_keeps_the_link_and_the_command_line_overrides(tmp_path):
    sim = SimProcess(None, EXAMPLES / "modbus-sil.plant.yaml",
                     ["--modbus", "127.0.0.1:0"]).start()
    try:
        cfg = tmp_path / "modbus-sil.yaml"
        shutil.copy(EXAMPLES / "modbus-sil.yaml", cfg)
        shutil.copy(EXAMPLES / "modbus-sil.scenario.yaml", tmp_path)
        sock = tmp_path / "ctl" / "control.sock"
        r = Running(cfg, "--socket", str(sock), "--set", f"drivers.plc.port={sim.modbus_port}")
        try:
            before = r.status()
            text = cfg.read_text()
            text = text.replace("tuning: {lam: 0.10, kd: 0.90, delta: 0.69}",
                                "tuning: {lam: 0.20, kd: 0.90, delta: 0.69}")
            text = text.replace("    op_high: 3.0", "    op_high: 2.5")
            cfg.write_text(text)
            out = r.cli("reload", "--json")
            assert out.returncode == 0, out.stdout + out.stderr
            ans = json.loads(out.stdout)
            assert [c["path"] for c in ans["changes"]] == ["loops.tic1.tuning.lam",
                                                           "loops.tic1.op_high"]
            time.sleep(0.5)
            after = r.status()
            lp = after["loops"]["tic1"]
            assert lp["tuning"]["lam"] == 0.2 and lp["op_limits"] == [-2.0, 2.5]
            assert lp["mode"] == "auto" and lp["quality"] == "good"
            assert after["scans"] > before["scans"]
            d0, d1 = before["drivers"]["plc"], after["drivers"]["plc"]
            assert d1["reconnects"] == d0["reconnects"] and d1["errors"] == d0["errors"] == 0
        finally:
            log = r.stop()
        assert "loops.tic1.tuning.lam: 0.1 -> 0.2" in log
    finally:
        sim.stop()
