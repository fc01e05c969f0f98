"""Retained state of the runtime: when :class:`RetainHook` saves (with fsync or not), warm starts,
and processes killed with SIGKILL or stopped with SIGTERM."""

from __future__ import annotations

import logging
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from runtime.block import LoopConfig
from runtime.clock import VirtualClock
from runtime.config.build import build
from runtime.config.validate import load_config
from runtime.housekeeping import RETAIN_FORMAT, RetainHook, retained_state, warm_start
from runtime.retain import RetainStore
from runtime.scan import Command
from tests.config.cli import EXAMPLES, REPO, smcrt_process
from tests.sil import rig

PAPER_41 = EXAMPLES / "paper-4.1-imsmc.yaml"


def _start(path, mode):
    return subprocess.Popen([sys.executable, "-m", "tests.runtime_retain_child", str(path), mode],
                            stdout=subprocess.PIPE, text=True, cwd=REPO)


class SaveSpy:
    """Records every save of a real store: (scan time, fsync asked, state); the file is still
    written by the store."""

    def __init__(self, store: RetainStore, ex):
        self.calls: list[tuple[float, bool, dict]] = []
        real = store.save

        def save(state, *, fsync=None, **kw):
            self.calls.append((ex.k * ex.period_ns / 1e9,
                               store.fsync if fsync is None else fsync, state))
            real(state, fsync=fsync, **kw)
        store.save = save


def _lockstep_41(tmp_path, *sets, history=False):
    cfg = load_config(PAPER_41, [f"retain.path={tmp_path / 'retain.json'}",
                                 "loops.tic1.initial_sp=1.0", *sets])
    rt = build(cfg, clock=VirtualClock(), history=history)
    rt.open()
    return rt


# -- when the hook saves -------------------------------------------------------------------

def test_lockstep_run_fsyncs_only_on_operator_changes_and_periodically(tmp_path):
    """(a) 300 s in AUTO with a moving output and 5 operator changes: the synced saves are at
    most the first, one per change, the periodic ones (every 10 s) and the final one; the
    output-only saves (no fsync) at most one per op_interval (1 s)."""
    rt = _lockstep_41(tmp_path, history=True)
    store, hook, ex = rt.retain.store, rt.retain, rt.executive
    assert hook.writer is None                       # lockstep: saves in the scan thread
    changes = {30.0: Command("tic1", "sp", 1.2), 80.0: Command("tic1", "tuning", {"kd": 0.8}),
               150.0: Command("tic1", "mode", "manual"),
               151.0: Command("tic1", "output", 0.9),
               152.0: Command("tic1", "mode", "auto")}
    t = 0.0
    for at, cmd in changes.items():
        rt.executive.run(duration=at - t, open_drivers=False)
        ex.submit(cmd)
        t = at
    rt.executive.run(duration=300.0 - t, open_drivers=False)
    ops = rt.history.loops["tic1"]["op"]
    assert len(ops) == 6000 and len(set(ops)) > 5000     # the output moved all along
    rt.shutdown()
    synced = store.fsyncs // 2                       # file + directory per synced save
    assert synced == hook.saves
    assert synced <= 1 + len(changes) + 300 // 10 + 1
    op_only = store.writes - synced
    assert op_only == hook.op_saves
    assert 250 <= op_only <= 300                     # at most one per second, and they happen
    state = RetainStore(tmp_path / "retain.json").load()
    assert state["loops"]["tic1"]["sp"] == 1.2 and state["loops"]["tic1"]["tuning"]["kd"] == 0.8


def test_a_change_is_fsynced_within_min_interval_plus_one_scan_and_never_lost(tmp_path):
    """(d) an SP change reaches a synced save within min_interval + one scan, even right after
    a synced save and while the SP changes every scan; the last change of a burst is saved."""
    rt = _lockstep_41(tmp_path, "retain.min_interval=0.5")
    ex = rt.executive
    spy = SaveSpy(rt.retain.store, ex)
    ex.run(duration=2.0, open_drivers=False)
    changed_at = []
    for k in range(1, 31):                           # a new SP every scan for 1.5 s
        ex.submit(Command("tic1", "sp", 1.0 + k / 100))
        ex.run(scans=1, open_drivers=False)
        changed_at.append((1.0 + k / 100, (ex.k - 1) * ex.period_ns / 1e9))
    ex.run(duration=2.0, open_drivers=False)
    synced = [(t, s["loops"]["tic1"]["sp"]) for t, sync, s in spy.calls if sync]
    for sp, t in changed_at:
        first = next(ts for ts, v in synced if ts >= t)
        assert first - t <= 0.5 + 0.05 + 1e-9, (sp, t, first)
    assert synced[-1][1] == 1.3 and synced[-1][0] <= changed_at[-1][1] + 0.5 + 1e-9
    gaps = [b[0] - a[0] for a, b in zip(synced, synced[1:])]
    assert min(gaps) >= 0.5 - 1e-9                   # rate-limited
    assert RetainStore(tmp_path / "retain.json").load()["loops"]["tic1"]["sp"] == 1.3


def test_sp_following_a_signal_is_saved_like_the_output(tmp_path):
    """In MANUAL with sp_track_pv_in_manual the SP target moves every scan with the PV: it is
    an automatic value, saved with the output (no fsync), not a setting."""
    rt = _lockstep_41(tmp_path, "loops.tic1.initial_mode=manual",
                      "loops.tic1.initial_output=0.5", "loops.tic1.sp_track_pv_in_manual=true")
    rt.executive.run(duration=60.0, open_drivers=False)
    hook = rt.retain
    assert rt.blocks["tic1"].sp_target > 0.1        # followed the PV up
    assert hook.saves == 1 + 5 and hook.op_saves >= 20     # first, at 10 ... 50 s


def test_write_failure_is_counted_not_raised_and_retried_with_fsync(tmp_path, caplog):
    directory = tmp_path / "state"
    directory.mkdir()
    store = RetainStore(directory / "retain.json", fsync=False)
    r = rig()
    hook = RetainHook(store, period=100.0, min_interval=0.0, retry=1.0)
    r.executive.housekeeping.append(hook)
    directory.rmdir()                                # the file system goes away
    with caplog.at_level(logging.ERROR, logger="runtime.housekeeping"):
        r.run(0.5)
    assert hook.errors == 1 and isinstance(hook.last_error, OSError)   # no retry within 1 s
    assert any("failed" in m for m in caplog.messages)
    directory.mkdir()
    r.run(1.0)
    assert hook.saves == 1 and hook.errors == 1
    assert RetainStore(directory / "retain.json").load()["loops"]["tic1"]["sp"] == 1.0


def test_background_write_failure_is_saved_again(tmp_path):
    directory = tmp_path / "state"
    directory.mkdir()
    store = RetainStore(directory / "retain.json", fsync=False)
    r = rig()
    hook = RetainHook(store, period=100.0, retry=0.2, background=True)
    r.executive.housekeeping.append(hook)
    directory.rmdir()
    r.run(0.05)                                      # the first save, submitted
    assert hook.writer.flush(timeout=10.0) and hook.writer.errors == 1
    directory.mkdir()
    r.executive.submit(Command("tic1", "sp", 1.5))
    r.run(0.5)                                       # seen, retried after 0.2 s with fsync
    assert hook.writer.flush(timeout=10.0)
    assert hook.saves == 2 and store.writes == 1
    assert RetainStore(directory / "retain.json").load()["loops"]["tic1"]["sp"] == 1.5
    assert hook.close(r.executive)


@pytest.mark.parametrize("kwargs, name", [({"period": 0.0}, "period"),
                                          ({"min_interval": -1.0}, "min_interval"),
                                          ({"op_interval": float("nan")}, "op_interval"),
                                          ({"retry": float("inf")}, "retry")])
def test_hook_rejects_bad_parameters(tmp_path, kwargs, name):
    with pytest.raises(ValueError, match=name):
        RetainHook(RetainStore(tmp_path / "r.json"), **kwargs)


def test_retain_options_are_validated_at_their_position(tmp_path):
    from runtime.config.loader import ConfigError
    with pytest.raises(ConfigError) as info:
        load_config(PAPER_41, [f"retain.path={tmp_path / 'r.json'}", "retain.period=2",
                               "retain.min_interval=3", "retain.op_interval=0"])
    text = "\n".join(map(str, info.value.issues))
    assert "retain.min_interval: must be <= retain.period (2 s)" in text
    assert "retain.op_interval: must be > 0" in text
    short = load_config(PAPER_41, [f"retain.path={tmp_path / 'r.json'}", "retain.period=0.2"])
    assert short.schema.retain.min_interval_s == 0.2     # the default: 1 s or the period


# -- warm starts ---------------------------------------------------------------------------

def test_warm_start_restores_mode_set_point_output_and_tuning(tmp_path):
    store = RetainStore(tmp_path / "r.json")
    r = rig()
    hook = RetainHook(store, period=60.0)
    r.executive.housekeeping.append(hook)
    r.run(20.0)
    for c in (Command("tic1", "sp", 1.4), Command("tic1", "tuning", {"kd": 0.7}),
              Command("tic1", "mode", "manual"), Command("tic1", "output", 0.25)):
        r.executive.submit(c)
    r.run(1.0)
    saved = retained_state(r.executive.blocks)
    r2 = rig()
    assert warm_start(r2.executive.blocks, store) == [f"warm start from {store.path}"]
    b = r2.block
    assert (b.mode.value, b.sp_target, b.manual_op, b.law.kd) == ("manual", 1.4, 0.25, 0.7)
    assert saved["loops"]["tic1"]["tuning"]["kd"] == 0.7


def test_a_file_written_before_the_format_marker_still_warm_starts(tmp_path):
    """The layout main's build() wrote: {"loops": ...} without "format"."""
    store = RetainStore(tmp_path / "r.json")
    r = rig()
    old = {"loops": {"tic1": {**r.block.retained(), "sp": 1.25, "op": 0.4}}}
    store.save(old)
    r2 = rig()
    assert warm_start(r2.executive.blocks, store) == [f"warm start from {store.path}"]
    assert (r2.block.sp_target, r2.block.op) == (1.25, 0.4)
    store.save({**old, "format": "smc-runtime/loops/99"})
    notes = warm_start(rig().executive.blocks, store)
    assert len(notes) == 1 and "format 'smc-runtime/loops/99'" in notes[0] and "cold" in notes[0]


def test_a_file_written_by_main_warm_starts_build(tmp_path):
    """tests/retained_state_main.json: written by main's build() (commit 14b0e39) for paper
    4.1 on a virtual clock, after SP 1.3 and kd 0.8 by command and an orderly shutdown."""
    path = tmp_path / "retain.json"
    shutil.copy(Path(__file__).with_name("retained_state_main.json"), path)
    rt = _lockstep_41(tmp_path)
    assert [n for n in rt.notes if n.startswith("retain:")] == [f"retain: warm start from {path}"]
    b = rt.blocks["tic1"]
    assert (b.mode.value, b.sp_target, b.law_spec.tuning["kd"]) == ("auto", 1.3, 0.8)
    assert b.op == 1.0806286239595024
    rt.executive.run(scans=1, open_drivers=False)
    rt.shutdown()
    state = RetainStore(path).load()
    assert state["format"] == RETAIN_FORMAT and state["loops"]["tic1"]["tuning"]["kd"] == 0.8


def test_retained_values_outside_limits_are_refused_with_warnings(tmp_path):
    store = RetainStore(tmp_path / "r.json")
    store.save({"format": RETAIN_FORMAT,
                "loops": {"tic1": {"mode": "sideways", "sp": 99.0, "manual_op": 0.1, "op": 0.1,
                                   "tuning": {"delta": -1}},
                          "ghost": {}}})
    r = rig(LoopConfig("tic1", sp_high=5.0, initial_mode="auto", initial_sp=1.0))
    notes = warm_start(r.executive.blocks, store)
    text = " | ".join(notes)
    assert notes[0] == f"warm start from {store.path}"
    assert "unknown loop 'ghost'" in text and "sp 99.0 outside" in text
    assert "mode 'sideways'" in text and "tuning refused" in text
    assert r.block.sp_target == 1.0 and r.block.law.delta == 0.69


def test_cold_start_without_a_file(tmp_path):
    r = rig()
    store = RetainStore(tmp_path / "none.json")
    assert warm_start(r.executive.blocks, store) == [f"no retained state in {store.path}: "
                                                     "cold start"]
    assert r.block.mode.value == "auto"


# -- processes -----------------------------------------------------------------------------

def test_sigkill_at_random_moments_never_loses_or_corrupts_state(tmp_path):
    path = tmp_path / "retain.json"
    rnd = random.Random(20261212)
    last_reported = 0
    for i in range(20):
        p = _start(path, "sp")
        first = p.stdout.readline().split()
        assert first[0] == "warm"
        if i == 0:
            assert first[1] == "cold"
        else:
            # warm start from exactly what the file held after the previous kill
            assert round(float(first[1]) * 1000) == expected
        time.sleep(rnd.uniform(0.05, 0.3))
        os.kill(p.pid, signal.SIGKILL)
        out, _ = p.communicate()
        # complete lines only: the kill may cut the last one short ("saved 12" of "saved 123")
        complete = out.split("\n")[:-1]
        saved = [int(line.split()[1]) for line in complete if line.startswith("saved ")]
        if saved:
            last_reported = saved[-1]
        state = RetainStore(path).load()          # always readable and valid
        assert state is not None
        n = round(state["loops"]["tic1"]["sp"] * 1000)
        # the last completed write, or the one in flight when the kill came after the rename
        assert n in (last_reported, last_reported + 1), (n, last_reported)
        expected = n
        last_reported = n


def test_warm_start_after_sigkill_resumes_from_an_output_at_most_op_interval_old(tmp_path):
    """(c) AUTO with a moving output, killed at random moments: the file's output is that of a
    scan at most op_interval (1 s) before the last completed scan (or of the scan in flight,
    when a save was due), and the next process starts from exactly that output."""
    path = tmp_path / "retain.json"
    rnd = random.Random(20261217)
    for i in range(4):
        p = _start(path, "auto")
        warm = p.stdout.readline().split()
        if i == 0:
            assert warm == ["warm", "cold"]
        else:
            assert float(warm[1]) == expected
        time.sleep(rnd.uniform(0.3, 1.0))
        os.kill(p.pid, signal.SIGKILL)
        out, _ = p.communicate()
        scans = [(float(t), float(op), int(n)) for _, t, op, n in
                 (line.split() for line in out.split("\n")[:-1] if line.startswith("scan "))]
        assert len(scans) > 100
        retained = RetainStore(path).load()["loops"]["tic1"]["op"]
        t_last, _, saves = scans[-1]
        at = [t for t, op, _ in scans if op == retained]
        if at:
            assert t_last - at[-1] <= 1.0 + 1e-9, (t_last, at[-1])
        else:           # saved in the scan after the last line: only if a save was due there
            t_save = min(t for t, _, n in scans if n == saves)
            assert t_last + 0.05 - t_save >= 1.0 - 1e-9
        expected = retained


def _stats(err: str) -> dict:
    m = re.search(r"retained state: (\d+) saves with fsync, (\d+) output-only saves without; "
                  r".*: (\d+) writes, (\d+) fsync calls", err)
    assert m, err
    return dict(zip(("saves", "op_saves", "writes", "fsyncs"), map(int, m.groups())))


def test_real_time_run_of_the_issue_reproduction_fsyncs_a_few_times(tmp_path):
    """(b) the reproduction of the issue (paper 4.1, scan 0.05 s, SP 1, retain on) in real
    time for 5 s: it made about 200 fsyncs in 100 scans; now the first and the final save are
    synced, the output is saved once a second without fsync, off the scan thread. With strace
    on the machine, the fsync system calls of the whole process are counted as well."""
    path = tmp_path / "retain.json"
    args = ["run", str(PAPER_41), "--set", f"retain.path={path}", "--set", "scan.period=0.05",
            "--set", "loops.tic1.initial_sp=1.0", "--duration", "5", "--status-every", "0"]
    strace = shutil.which("strace")
    counts = tmp_path / "strace.txt"
    if strace:
        cmd = [strace, "-f", "-c", "-e", "trace=fsync,fdatasync", "-o", str(counts),
               sys.executable, "-m", "runtime.cli.main", *args]
        proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=120)
    else:
        proc = subprocess.run([sys.executable, "-m", "runtime.cli.main", *args], cwd=REPO,
                              capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    st = _stats(proc.stderr)
    assert st["saves"] == 2 and st["fsyncs"] == 4        # the first save and the final one
    assert 3 <= st["op_saves"] <= 6 and st["writes"] <= st["saves"] + st["op_saves"]
    if strace and counts.exists():
        m = re.search(r"^\s*[\d.]+\s+[\d.]+\s+\d+\s+(\d+)(?:\s+\d+)?\s+fsync$",
                      counts.read_text(), re.M)
        assert m and int(m.group(1)) == st["fsyncs"], counts.read_text()
    state = RetainStore(path).load()
    assert state["format"] == RETAIN_FORMAT and state["loops"]["tic1"]["sp"] == 1.0
    assert state["loops"]["tic1"]["op"] != 0.0


def test_real_time_sp_change_is_saved_on_change_not_at_the_period(tmp_path):
    """(d) in real time: an SP set through the control socket is saved because it changed,
    not at the next periodic save (period 60 s here). The exact bound, min_interval + one
    scan, is checked in lockstep above; here a wall-clock bound far below the period (10 s)
    tells the two apart without depending on the machine's load."""
    path, sock = tmp_path / "retain.json", tmp_path / "ctl.sock"
    p = smcrt_process("run", str(PAPER_41), "--set", f"retain.path={path}", "--set",
                      "retain.period=60", "--set", "loops.tic1.initial_sp=1.0",
                      "--status-every", "0", "--socket", str(sock))
    try:
        deadline = time.monotonic() + 60
        while not path.exists() and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(0.3)
        out = subprocess.run([sys.executable, "-m", "runtime.cli.main", "set", "tic1", "--sp", "1.7",
                              "--socket", str(sock)], cwd=REPO, capture_output=True,
                             text=True, timeout=60)
        t_set = time.monotonic()
        assert out.returncode == 0, out.stderr
        while time.monotonic() < t_set + 30:
            st = RetainStore(path).load()
            if st and st["loops"]["tic1"]["sp"] == 1.7:
                break
            time.sleep(0.01)
        latency = time.monotonic() - t_set
        assert st["loops"]["tic1"]["sp"] == 1.7
        assert latency < 10.0, latency
    finally:
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=30)
    assert p.returncode == 0, err
    assert _stats(err)["saves"] >= 2


def test_sigterm_saves_the_final_state_once_with_fsync(tmp_path):
    path = tmp_path / "retain.json"
    p = smcrt_process("run", str(PAPER_41), "--set", f"retain.path={path}", "--set",
                      "loops.tic1.initial_sp=1.0", "--status-every", "0")
    try:
        deadline = time.monotonic() + 60
        while not path.exists() and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(1.5)
    finally:
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=30)
    assert p.returncode == 0, err
    st = _stats(err)
    assert st["fsyncs"] == 2 * st["saves"] and st["saves"] == 2
    assert RetainStore(path).load()["loops"]["tic1"]["mode"] == "auto"
