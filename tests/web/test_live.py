"""What the faceplate is fed: the samples and trend rows the scan's end adds to a snapshot
(bounded, no sort), the trend rings, histograms and JSON without NaN; and the trend of a
restarted interface process, seeded by the scan's end."""

from __future__ import annotations

import json
import math
import os
import signal
import time
from array import array

import pytest

from runtime.interface_channel import ScanEnd, trend_row
from runtime.scan import Ring
from runtime.web.live import Trends, overview, plain
from runtime.web.metrics import BUCKETS, Histogram
from tests.interfaces.helpers import children as _children
from tests.interfaces.helpers import running_rig
from tests.web.conftest import Client, USERS, start_runtime, stop_runtime, until


def _ints(data: bytes) -> list[int]:
    a = array("q")
    a.frombytes(data)
    return list(a)


def test_ring_since_gives_each_sample_once_across_the_wrap():
    r = Ring(8)
    seen, cursor = [], 0
    for batch in ([1, 2, 3], [4, 5, 6, 7, 8, 9], [], [10]):
        for v in batch:
            r.push(v)
        data, cursor = r.since(cursor)
        seen += _ints(data)
    assert seen == list(range(1, 11))
    for v in range(11, 31):                     # more than the ring holds: the newest 8
        r.push(v)
    data, cursor = r.since(cursor)
    assert _ints(data) == list(range(23, 31)) and cursor == 30
    for v in range(31, 40):
        r.push(v)
    assert _ints(r.since(cursor, limit=3)[0]) == [37, 38, 39]
    r.clear()
    assert r.since(r.pushed) == (b"", 39)


def test_the_scan_end_adds_new_samples_and_keeps_trend_rows():
    with running_rig(period=0.01) as rig:
        end = ScanEnd(rig.executive, 0.05, history=5, samples=True)
        time.sleep(1.0)
        rig.executive.stop()
    ex = rig.executive
    assert len(end.rows) == 5 and end.rows.maxlen == 5
    wall, values = end.rows[-1]
    snap = end.latest
    assert (wall, values) == trend_row(snap)
    st = snap["loops"]["tic1"]
    assert values == ((st["sp_target"], st["pv"], st["op"]),)
    # the samples of one snapshot are those pushed since the one before: at most what the
    # scans between them pushed (a few at 10 ms per 50 ms), never the whole ring
    n = len(_ints(snap["samples"]["latency"]))
    assert 0 < n <= ex.scan_stats.latency_ns.pushed
    assert set(snap["samples"]["tasks"]) == set(ex.stats)
    # OPC UA and the Modbus view alone (no kind with a trend): snapshots as before
    with running_rig(period=0.01) as rig2:
        plain_end = ScanEnd(rig2.executive, 0.05)
        time.sleep(0.3)
        rig2.executive.stop()
    assert "samples" not in plain_end.latest and not plain_end.rows


def test_trends_histograms_and_plain_json():
    snap = {"wall_time": 100.0, "t": 1.0, "scan": {}, "alarms": {},
            "loops": {"a": {"sp_target": 1.0, "pv": math.nan, "op": 2.0},
                      "b": {"sp_target": 3.0, "pv": 4.0, "op": math.inf}}}
    tr = Trends(["a", "b"], 3, history=[(90.0, ((0.0, 0.5, 1.0), (1.0, 2.0, 3.0)))])
    for k in range(4):
        tr.add({**snap, "wall_time": 100.0 + k})
    a = tr.series("a")
    assert a["t"] == [101.0, 102.0, 103.0] and a["pv"] == [None] * 3    # ring of 3, NaN null
    assert tr.series("b", since=102.0)["op"] == [None]
    assert Trends(["a", "b"], 10, history=[(90.0, ((0.0, 0.5, 1.0), (1.0, 2.0, 3.0)))]
                  ).series("b")["pv"] == [2.0]
    with pytest.raises(KeyError):
        tr.series("c")
    json.loads(json.dumps(overview(snap), allow_nan=False))          # valid JSON, no NaN
    assert plain([1.0, -math.inf, {"x": (math.nan,)}]) == [1.0, None, {"x": [None]}]
    h = Histogram()
    h.add(array("q", [5_000, 10_000, 10_001, 2_000_000_000]).tobytes())
    buckets = dict(h.buckets())
    assert buckets[repr(BUCKETS[0])] == 2            # 5 us and exactly 10 us: le 1e-05
    assert buckets["2.5e-05"] == 3 and buckets["1.0"] == 3 and buckets["+Inf"] == 4
    assert h.sum == pytest.approx(2.000025001)


def test_a_restarted_interface_process_shows_the_trend_from_before(tmp_path):
    rt = start_runtime(tmp_path)
    try:
        c = Client(rt.url)
        assert c.login("alice", USERS["alice"][0]) == 200
        time.sleep(2.0)
        before = json.loads(c.get("/api/trend/tic1")[2])
        assert len(before["t"]) >= 10
        [child] = _children(rt.proc.pid)
        os.kill(child, signal.SIGKILL)
        until(lambda: _children(rt.proc.pid) and _children(rt.proc.pid) != [child], 30)

        def served():
            try:
                return Client(rt.url).get("/healthz")[0] == 200
            except OSError:
                return False
        until(served, 60)
        c2 = Client(rt.url)                          # the sessions went with the old child
        assert c2.login("alice", USERS["alice"][0]) == 200
        after = json.loads(c2.get("/api/trend/tic1")[2])
        # rows from before the kill, from the scan's end, and new ones after
        assert before["t"][0] in after["t"] and after["t"][-1] > before["t"][-1]
    finally:
        stop_runtime(rt)


def test_online_settings_are_taken_in_place_others_refused():
    from runtime.web.app import WebFaceplate, WebSchema
    from tests.interfaces.helpers import scan_link
    with running_rig() as rig:
        link = scan_link(rig.executive, 0.05)
        face = WebFaceplate(link, port=0)
        notes = face.reconfigure(WebSchema(port=0, update_interval=0.5, allow_anonymous=True,
                                           write_timeout=3.0))
        assert (face.update_interval, face.allow_anonymous, face.write_timeout) == (
            0.5, True, 3.0)
        assert any(n.startswith("write_timeout 2 -> 3") for n in notes) and len(notes) == 3
        with pytest.raises(ValueError, match="max_streams change"):
            face.reconfigure(WebSchema(port=0, max_streams=5))
        assert face.reconfigure(WebSchema(port=0, update_interval=0.5, allow_anonymous=True,
                                          write_timeout=3.0)) == []
        link.close()
