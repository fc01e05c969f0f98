"""The alarm journal (runtime/alarm_journal.py) of a real ``smcrt run``: alarms, a shelve and
an acknowledgement through the real CLI land in the file with their wall-clock time and
source, a restart appends to it, ``smcrt alarms`` prints it; and the writer never raises."""

from __future__ import annotations

import json
import re
import time

from runtime.alarm_journal import AlarmJournal, JournalEvents, read_journal
from runtime.alarms import AlarmEvent
from tests.commission.helpers import smcrt
from tests.online.plant import PLANT, edit, write
from tests.online.test_reload import Running

JOURNALLED = edit(PLANT, alarms="alarms: {deviation: 1.0, pv_high: 80.0}") + \
    "alarm_journal:\n  path: alarms.jsonl\n"


def _wait(cond, timeout=20.0):
    t_end = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < t_end, "condition not reached"
        time.sleep(0.1)


def test_the_journal_of_a_run_survives_a_restart_and_names_who_did_what(tmp_path):
    cfg = write(tmp_path, JOURNALLED)
    r = Running(cfg)
    try:
        # the SP step 50 -> 55 at start: |SP - PV| > 1 raises deviation at once
        _wait(lambda: "deviation" in r.loop()["alarms"])
        out = r.cli("shelve", "tic1", "deviation", "600")
        assert out.returncode == 0 and out.stdout.strip() == "deviation shelved for 600 s"
        assert "deviation" not in r.loop()["alarms"]                      # not annunciated
        assert r.loop()["alarm_states"]["deviation"]["shelved_until"] is not None
        bad = r.cli("shelve", "tic1", "deviation", "1e9")
        assert bad.returncode == 1 and "max_shelve" in bad.stderr
        assert r.cli("unshelve", "tic1", "deviation").returncode == 0
        assert r.cli("ack", "tic1", "--alarm", "deviation").returncode == 0
    finally:
        r.stop()
    first = read_journal(tmp_path / "alarms.jsonl")
    kinds = [(e["alarm"], e["kind"]) for e in first if e["source"] == "tic1"]
    assert kinds[:4] == [("deviation", "active"), ("deviation", "shelved"),
                         ("deviation", "unshelved"), ("deviation", "acknowledged")]
    shelved = next(e for e in first if e["kind"] == "shelved")
    assert shelved["by"].startswith("socket:uid=") and shelved["priority"] == "medium"
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{3}Z", shelved["utc"])
    r = Running(cfg)                                           # a restart appends
    try:
        _wait(lambda: len(read_journal(tmp_path / "alarms.jsonl")) > len(first))
    finally:
        r.stop()
    both = read_journal(tmp_path / "alarms.jsonl")
    assert both[:len(first)] == first and [e["utc"] for e in both] == sorted(e["utc"] for e in both)
    out = smcrt("alarms", str(cfg), "--last", "0", timeout=60)
    assert out.returncode == 0
    lines = out.stdout.splitlines()
    assert len(lines) == len(both) and "deviation" in lines[0] and "shelved" in lines[1]
    js = smcrt("alarms", str(cfg), "--json", "--last", "2", timeout=60)
    assert json.loads(js.stdout) == both[-2:]


def test_a_config_without_a_journal_says_so(tmp_path):
    out = smcrt("alarms", str(write(tmp_path, PLANT)), timeout=60)
    assert out.returncode == 2 and "has no alarm_journal section" in out.stderr


def test_a_journal_that_cannot_write_counts_and_never_raises(tmp_path):
    (tmp_path / "d").mkdir()
    j = AlarmJournal(tmp_path / "d" / "alarms.jsonl", max_bytes=300, backups=2)
    events = JournalEvents(j, maxlen=10)
    for k in range(8):
        events.append(AlarmEvent(float(k), "tic1", "pv_high", True, "x" * 40, "active",
                                 "medium"))
    j.close()
    assert j.written == 8 and len(events) == 8
    assert [e["t"] for e in read_journal(tmp_path / "d" / "alarms.jsonl")] == \
        [float(k) for k in range(8)][-len(read_journal(tmp_path / "d" / "alarms.jsonl")):]
    assert (tmp_path / "d" / "alarms.jsonl.1").exists()          # rotated by size
    j2 = AlarmJournal(tmp_path / "d" / "alarms.jsonl")
    (tmp_path / "d" / "alarms.jsonl").unlink()
    (tmp_path / "d" / "alarms.jsonl").mkdir()                    # a directory: writes fail
    j2.put(AlarmEvent(9.0, "tic1", "pv_high", False, "cleared", "cleared", "medium"))
    j2.close()
    assert (j2.written, j2.dropped, j2.errors) == (0, 1, 1)
