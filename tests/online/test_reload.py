"""Online change of a running ``smcrt run`` (a process of its own, real time, the built-in
simulated plant, its real control socket), through the real ``smcrt reload | diff | apply``
CLI and SIGHUP."""

from __future__ import annotations

import json
import signal
import subprocess
import time
from pathlib import Path

import pytest

from runtime.control import request
from runtime.trend import read_trend
from tests.commission.helpers import REPO, smcrt, smcrt_argv
from tests.online.plant import PLANT, edit, write


class Running:
    """``smcrt run CONFIG`` until its control socket answers; ``stop()`` sends SIGTERM."""

    def __init__(self, cfg: Path, *extra: str):
        self.cfg, self.sock = cfg, cfg.parent / "ctl" / "control.sock"
        # the log to a file: a pipe nobody reads while the test runs would block the logging
        # scan thread once full
        self.log = cfg.parent / f"run-{time.monotonic_ns()}.log"
        with open(self.log, "w") as err:
            self.proc = subprocess.Popen(smcrt_argv("run", str(cfg), "--status-every", "0",
                                                    *extra),
                                         cwd=REPO, stdout=subprocess.DEVNULL, stderr=err)
        for _ in range(300):
            if self.proc.poll() is not None:
                raise RuntimeError(f"smcrt run exited: {self.log.read_text()}")
            try:
                if self.status()["scans"] > 0:
                    return
            except (OSError, ValueError, KeyError):
                pass
            time.sleep(0.1)
        self.stop()
        raise RuntimeError("the runtime's control socket did not answer")

    def status(self) -> dict:
        return request(self.sock, {"op": "status"}, timeout=5.0)["status"]

    def loop(self) -> dict:
        return self.status()["loops"]["tic1"]

    def cli(self, *args: str) -> subprocess.CompletedProcess:
        return smcrt(*args, "--socket", str(self.sock), timeout=60)

    def stop(self) -> str:
        """SIGTERM, wait; returns the process's log (stderr)."""
        if self.proc.poll() is None:
            self.proc.terminate()
        try:
            self.proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        return self.log.read_text()


@pytest.fixture
def running(tmp_path):
    r = Running(write(tmp_path))
    yield r
    r.stop()


def _state(loop: dict) -> tuple:
    return loop["tuning"], loop["model"], loop["op_limits"], loop["sp_limits"]


NEW_TUNING = "tuning: {lam: 0.9, kd: 0.5, delta: 0.6}"


def test_reload_of_a_tuning_during_auto_is_bumpless(running, tmp_path):
    time.sleep(1.5)                        # the SP step 50 -> 55 is under way
    write(tmp_path, edit(PLANT, tuning=NEW_TUNING, op_high="op_high: 19.0"))
    out = running.cli("reload", "--json")
    assert out.returncode == 0, out.stdout + out.stderr
    ans = json.loads(out.stdout)
    assert ans["applied"] and {c["path"] for c in ans["changes"]} == {
        "loops.tic1.tuning.lam", "loops.tic1.tuning.kd", "loops.tic1.tuning.delta",
        "loops.tic1.op_high"}
    t_reload = ans["scan_time"]
    lp = running.loop()
    assert lp["mode"] == "auto" and lp["tuning"] == {"lam": 0.9, "kd": 0.5, "delta": 0.6}
    assert lp["op_limits"] == [0.0, 19.0]
    time.sleep(2.0)
    log = running.stop()
    assert "reload of" in log and "loops.tic1.tuning.lam: 0.6 -> 0.9" in log
    trend = read_trend(tmp_path / "trend.csv")["tic1"]
    t, op = trend["t"], trend["op"]
    moves = [(t[i], abs(op[i] - op[i - 1])) for i in range(1, len(t))]
    before = max(m for ti, m in moves if ti < t_reload)
    after = [m for ti, m in moves if ti >= t_reload]
    assert len(after) > 50 and sum(ti < t_reload for ti, _ in moves) > 50
    print(f"largest per-scan output move before the reload {before:.4g}, after {max(after):.4g}")
    assert max(after) <= before, (max(after), before)
    # the scan that applied the reload and the next one moved no more than the loop did
    i = next(i for i, ti in enumerate(t) if ti >= t_reload)
    assert abs(op[i] - op[i - 1]) <= before and abs(op[i + 1] - op[i]) <= before


def test_reload_of_an_invalid_file_changes_nothing(running, tmp_path):
    before = _state(running.loop())
    cfg = write(tmp_path, edit(PLANT, op_high="op_hgh: 19.0", tuning=NEW_TUNING))
    expected = smcrt("validate", str(cfg)).stderr.splitlines()[:-1]      # FILE:LINE:COL: ...
    assert expected and all(line.startswith(f"{cfg}:") for line in expected)
    out = running.cli("reload")
    assert out.returncode == 1
    assert out.stdout.splitlines()[:len(expected)] == expected
    assert "nothing changed" in out.stdout
    assert _state(running.loop()) == before


def test_offline_changes_refuse_the_whole_reload_and_partial_applies_the_rest(running, tmp_path):
    before = _state(running.loop())
    text = edit(PLANT, period="period: 0.04", op_high="op_high: 18.0")
    text = text.replace("loops:\n", """\
  plant2:
    kind: sim
    channels:
      - plant: {num: [1.0], den: [1.0, 1.0]}
        actuator: u2
        sensor: y2
loops:
  fic2:
    law: pid
    model: {kind: foptd, gain: 1.0, tau: 1.0, dead_time: 0.5}
    tuning: auto
    pv: y2
    op: u2
""")
    write(tmp_path, text)
    out = running.cli("reload", "--json")
    assert out.returncode == 1
    ans = json.loads(out.stdout)
    reasons = {c["path"]: c["reason"] for c in ans["restart"]}
    assert set(reasons) == {"scan.period", "drivers.plant2", "loops.fic2"}
    assert "sample time" in reasons["scan.period"]
    assert reasons["drivers.plant2"].startswith("driver added")
    assert reasons["loops.fic2"].startswith("loop added")
    assert not ans["applied"] and _state(running.loop()) == before

    table = running.cli("reload", "--partial")
    assert table.returncode == 0, table.stdout + table.stderr
    assert "loops.tic1.op_high: 20.0 -> 18.0  [online (loop)]" in table.stdout
    assert "scan.period: 0.02 -> 0.04  [RESTART: " in table.stdout
    lp = running.loop()
    assert lp["op_limits"] == [0.0, 18.0] and lp["tuning"] == before[0]
    st = running.status()
    assert st["period"] == 0.02 and set(st["loops"]) == {"tic1"}
    again = json.loads(running.cli("diff", str(tmp_path / "plant.yaml"), "--json").stdout)
    assert {c["path"] for c in again["restart_pending"]} == {"scan.period", "drivers.plant2",
                                                           "loops.fic2"}


def test_diff_shows_the_changes_and_applies_nothing(running, tmp_path):
    before = _state(running.loop())
    edited = write(tmp_path, edit(PLANT, tuning=NEW_TUNING), "edited.yaml")
    out = running.cli("diff", str(edited))
    assert out.returncode == 0, out.stderr
    assert "loops.tic1.tuning.lam: 0.6 -> 0.9  [online (law)]" in out.stdout
    assert "would apply online" in out.stdout
    dry = running.cli("reload", str(edited), "--dry-run")
    assert dry.returncode == 0 and "dry run" in dry.stdout
    assert _state(running.loop()) == before


def test_diff_without_a_runtime_says_so(tmp_path):
    out = smcrt("diff", str(write(tmp_path)), "--socket", str(tmp_path / "none.sock"))
    assert out.returncode == 3 and "no runtime is listening" in out.stderr


def test_apply_a_fragment_writes_the_file_and_reloads_it(running, tmp_path):
    cfg = tmp_path / "plant.yaml"
    frag = tmp_path / "frag.yaml"
    frag.write_text("loops:\n  tic1:\n    tuning: {lam: 0.8, kd: 0.6, delta: 0.65}\n"
                    "    op_high: 17.5\n", encoding="utf-8")
    before = _state(running.loop())
    dry = running.cli("apply", str(frag), "--dry-run", "--json")     # the review
    assert dry.returncode == 0, dry.stdout + dry.stderr
    review = json.loads(dry.stdout)
    assert review["ok"] and not review["applied"] and review["message"].startswith("dry run: ")
    assert {c["path"] for c in review["changes"]} == {
        "loops.tic1.tuning.lam", "loops.tic1.tuning.kd", "loops.tic1.tuning.delta",
        "loops.tic1.op_high"}
    assert cfg.read_text() == PLANT and _state(running.loop()) == before
    assert not (tmp_path / "plant.yaml.bak").exists()
    out = running.cli("apply", str(frag))
    assert out.returncode == 0, out.stdout + out.stderr
    lp = running.loop()
    assert lp["tuning"] == {"lam": 0.8, "kd": 0.6, "delta": 0.65} and lp["op_limits"][1] == 17.5
    text = cfg.read_text()
    assert "tuning: {lam: 0.8, kd: 0.6, delta: 0.65}" in text and "op_high: 17.5" in text
    assert "# tic1 on a fast" not in text and text.startswith("description:")
    assert (tmp_path / "plant.yaml.bak").read_text() == PLANT
    assert smcrt("validate", str(cfg)).returncode == 0
    assert json.loads(running.cli("diff", str(cfg), "--json").stdout)["changes"] == []

    bad = tmp_path / "bad.yaml"                     # a law kind is not an online change
    bad.write_text("loops:\n  tic1:\n    law: pid\n    op_high: 16.0\n", encoding="utf-8")
    out = running.cli("apply", str(bad))
    assert out.returncode == 1, out.stdout
    assert "apply: refused: a fragment may change one running loop's online settings only: " \
           "law: a different law kind" in out.stdout
    assert cfg.read_text() == text
    assert running.loop()["op_limits"][1] == 17.5


def test_apply_a_bumptest_proposal(running, tmp_path):
    from runtime.commission.proposal import make_proposal
    from runtime.config.validate import load_config
    from runtime.models import ProcessModel

    cfg = tmp_path / "plant.yaml"
    model = ProcessModel("foptd", 2.1, 0.65, 0.75)
    prop = make_proposal(load_config(cfg), "tic1", model, {"lam": 0.7, "kd": 0.8, "delta": 0.7},
                         dest=tmp_path / "plant.proposal.yaml",
                         model_comments=["identified by a bump test (test)"])
    out = running.cli("apply", prop.path)
    assert out.returncode == 0, out.stdout + out.stderr
    lp = running.loop()
    assert lp["model"] == model.to_dict() and lp["tuning"] == {"lam": 0.7, "kd": 0.8, "delta": 0.7}
    assert lp["mode"] == "auto"
    assert cfg.read_text() == Path(prop.path).read_text()          # the file runs what applies


def test_sighup_reloads_the_running_file(running, tmp_path):
    write(tmp_path, edit(PLANT, tuning=NEW_TUNING))
    running.proc.send_signal(signal.SIGHUP)
    for _ in range(100):
        if running.loop()["tuning"]["lam"] == 0.9:
            break
        time.sleep(0.05)
    assert running.loop()["tuning"] == {"lam": 0.9, "kd": 0.5, "delta": 0.6}
    write(tmp_path, edit(PLANT, tuning=NEW_TUNING, op_high="op_high: nope"))
    running.proc.send_signal(signal.SIGHUP)
    time.sleep(1.0)
    assert running.proc.poll() is None and running.loop()["op_limits"] == [0.0, 20.0]
    log = running.stop()
    assert "from signal:SIGHUP: loops.tic1.tuning.lam: 0.6 -> 0.9" in log
    assert "reload of" in log and "validation error(s): nothing changed" in log
    assert f"{tmp_path / 'plant.yaml'}:" in log and "loops.tic1.op_high: " in log   # file:line


FRAGMENT = ("loops:\n  tic1:\n    tuning: {lam: 0.8, kd: 0.6, delta: 0.65}\n"
            "    op_high: 17.5\n")
OLD = ({"lam": 0.6, "kd": 0.7, "delta": 0.7}, [0.0, 20.0])
NEW = ({"lam": 0.8, "kd": 0.6, "delta": 0.65}, [0.0, 17.5])


@pytest.mark.parametrize("kill_after", [0.0, 0.05, 0.1, 0.15, 0.2, 0.3, "answer"])
def test_sigkill_during_an_apply_leaves_the_old_or_the_new_config_never_a_mix(tmp_path,
                                                                             kill_after):
    """``smcrt apply`` of a fragment (tuning + OP limit), the runtime killed (SIGKILL) at a
    moment around it, then restarted (warm start from its retained state): what runs is
    wholly the old or wholly the new configuration, and it is what the file says."""
    from runtime.config.validate import load_config

    cfg = write(tmp_path)
    frag = tmp_path / "frag.yaml"
    frag.write_text(FRAGMENT, encoding="utf-8")
    r = Running(cfg)
    try:
        time.sleep(0.3)                       # a retained state of the old config exists
        client = subprocess.Popen(smcrt_argv("apply", str(frag), "--socket", str(r.sock)),
                                  cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                  text=True)
        if kill_after == "answer":            # right after the answer: before a retain save?
            client.wait(60)
        else:
            time.sleep(kill_after)
        r.proc.send_signal(signal.SIGKILL)
        r.proc.wait(20)
        client.communicate(timeout=60)
    finally:
        r.stop()
    on_disk = load_config(cfg)                # the file validates: wholly one text
    s = on_disk.loops["tic1"]
    file_state = (dict(s.tuning), [s.schema.op_low, s.schema.op_high])
    assert file_state in (OLD, NEW)
    again = Running(cfg)
    try:
        lp = again.loop()
        running_state = (lp["tuning"], lp["op_limits"])
    finally:
        again.stop()
    print(f"killed {kill_after} s after the apply started: "
          f"{'new' if running_state == NEW else 'old'}")
    assert running_state == file_state
    if kill_after == "answer":
        assert running_state == NEW


def test_the_retained_fingerprint_follows_a_reload(tmp_path):
    """After a reload, an operator's online tuning is retained over a restart: the retained
    ``configured`` fingerprint is the reloaded file's (were it the old file's, the warm start
    would see an edited configuration and drop the operator's tuning)."""
    cfg = write(tmp_path)
    r = Running(cfg)
    try:
        write(tmp_path, edit(PLANT, tuning=NEW_TUNING))
        assert r.cli("reload").returncode == 0
        ans = request(r.sock, {"op": "command", "loop": "tic1", "action": "tuning",
                               "value": {"lam": 1.1}})
        assert ans["ok"], ans
        time.sleep(0.5)                        # retain.min_interval 0.1 s: saved with fsync
    finally:
        r.stop()
    again = Running(cfg)
    try:
        assert again.loop()["tuning"] == {"lam": 1.1, "kd": 0.5, "delta": 0.6}
    finally:
        again.stop()
