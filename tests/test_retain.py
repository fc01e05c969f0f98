"""Retained state: atomic checksummed file, corrupt-file handling, background writer, real SIGKILLs.

When the runtime saves (the policy) is tested with :class:`runtime.housekeeping.RetainHook` in
``tests/test_runtime_retain.py``."""

from __future__ import annotations

import json
import logging
import math
import os
import random
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

from runtime.retain import (
    FORMAT,
    VERSION,
    BackgroundWriter,
    RetainError,
    RetainStore,
    copy_state,
)
from tests.retain_child import make_state

CHILD = Path(__file__).with_name("retain_child.py")
REPO = Path(__file__).resolve().parents[1]


def bits(x: float) -> bytes:
    return struct.pack("<d", x)


def fixed_clock(t=1_700_000_000.5):
    return lambda: t


def state_a():
    return {"loops": {"TIC101": {"mode": "AUTO", "sp": 0.1 + 0.2, "manual_op": 31.0,
                                 "tuning": {"lam": 1e-300, "kd": 5e-324, "z": -0.0}},
                      "FIC\u00e9": {"mode": "MANUAL", "sp": 12, "manual_op": None,
                                    "tuning": {"on": True, "table": [1.5, 2, "x"]}}}}


def files(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.iterdir())


# -- the store -----------------------------------------------------------------------------

def test_round_trip_is_exact_and_records_metadata(tmp_path):
    store = RetainStore(tmp_path / "retain.json", clock=fixed_clock())
    state = state_a()
    store.save(state)
    record = RetainStore(tmp_path / "retain.json").load_record()
    assert record.state == state
    tuning = record.state["loops"]["TIC101"]["tuning"]
    for key in ("lam", "kd", "z"):
        assert bits(tuning[key]) == bits(state["loops"]["TIC101"]["tuning"][key])
    assert bits(record.state["loops"]["TIC101"]["sp"]) == bits(0.1 + 0.2)
    assert record.written_at == 1_700_000_000.5
    assert record.version == VERSION and record.source == tmp_path / "retain.json"
    data = (tmp_path / "retain.json").read_bytes()
    raw = json.loads(data)
    assert raw["format"] == FORMAT and len(raw["sha256"]) == 64
    canonical = json.dumps(raw, sort_keys=True, separators=(",", ":"), ensure_ascii=True)
    assert data == canonical.encode() + b"\n"  # one line of canonical JSON


def test_same_state_and_clock_give_identical_bytes(tmp_path):
    for name in ("a.json", "b.json"):
        RetainStore(tmp_path / name, clock=fixed_clock()).save(state_a())
    assert (tmp_path / "a.json").read_bytes() == (tmp_path / "b.json").read_bytes()


def test_missing_file_is_a_cold_start(tmp_path):
    store = RetainStore(tmp_path / "retain.json")
    assert store.load() is None
    assert files(tmp_path) == []


def test_directory_must_exist(tmp_path):
    with pytest.raises(ValueError, match="path"):
        RetainStore(tmp_path / "nope" / "retain.json")


def test_unreadable_path_raises_retain_error(tmp_path):
    (tmp_path / "retain.json").mkdir()  # a directory where the file should be
    with pytest.raises(RetainError):
        RetainStore(tmp_path / "retain.json").load()


def _valid_bytes(tmp_path, state=None):
    store = RetainStore(tmp_path / "ref.json", backup=False, fsync=False)
    store.save(state if state is not None else state_a())
    data = (tmp_path / "ref.json").read_bytes()
    (tmp_path / "ref.json").unlink()
    return data


def _rechecksummed(obj) -> bytes:
    """``obj`` with a *correct* checksum, so only the check under test can reject it."""
    import hashlib
    body = {k: v for k, v in obj.items() if k != "sha256"}
    canon = json.dumps(body, sort_keys=True, separators=(",", ":"), ensure_ascii=True)
    obj = dict(body, sha256=hashlib.sha256(canon.encode()).hexdigest())
    return json.dumps(obj).encode()


def _damage(kind: str, good: bytes) -> bytes:
    if kind == "truncated":
        return good[: len(good) // 2]
    if kind == "truncated_by_one":
        return good[:-2]  # the newline and the closing brace
    if kind == "empty":
        return b""
    if kind == "garbage":
        return random.Random(7).randbytes(500)
    if kind == "bad_checksum":
        obj = json.loads(good)
        obj["state"]["loops"]["TIC101"]["sp"] = 99.0  # a hand edit: valid JSON, old checksum
        return json.dumps(obj).encode()
    if kind == "no_checksum":
        obj = json.loads(good)
        del obj["sha256"]
        return json.dumps(obj).encode()
    if kind == "wrong_version":
        obj = json.loads(good)
        obj["version"] = VERSION + 1
        return _rechecksummed(obj)
    if kind == "wrong_format":
        obj = json.loads(good)
        obj["format"] = "something-else"
        return _rechecksummed(obj)
    if kind == "not_an_object":
        return b"[1, 2, 3]\n"
    if kind == "state_not_object":
        obj = json.loads(good)
        obj["state"] = [1, 2]
        return _rechecksummed(obj)
    raise AssertionError(kind)


DAMAGES = ["truncated", "truncated_by_one", "empty", "garbage", "bad_checksum", "no_checksum",
           "wrong_version", "wrong_format", "not_an_object", "state_not_object"]


@pytest.mark.parametrize("kind", DAMAGES)
def test_damaged_file_gives_cold_start_and_is_renamed_aside(tmp_path, caplog, kind):
    bad = _damage(kind, _valid_bytes(tmp_path))
    path = tmp_path / "retain.json"
    path.write_bytes(bad)
    with caplog.at_level(logging.ERROR, logger="runtime.retain"):
        assert RetainStore(path).load() is None
    assert not path.exists()
    aside = tmp_path / "retain.json.corrupt-1"
    assert aside.read_bytes() == bad
    messages = [r.getMessage() for r in caplog.records if r.levelno >= logging.ERROR]
    assert any("corrupt" in m and str(path) in m and str(aside) in m for m in messages)


def test_corrupt_files_are_numbered(tmp_path):
    path = tmp_path / "retain.json"
    for n in (1, 2, 3):
        path.write_bytes(b"{not json")
        assert RetainStore(path).load() is None
        assert (tmp_path / f"retain.json.corrupt-{n}").exists()


def test_backup_is_used_when_the_main_file_is_corrupt(tmp_path, caplog):
    path = tmp_path / "retain.json"
    store = RetainStore(path)
    first, second = make_state(1), make_state(2)
    store.save(first)
    store.save(second)
    assert RetainStore(path.with_name("retain.json.bak"), backup=False).load() == first
    path.write_bytes(path.read_bytes()[:100])
    with caplog.at_level(logging.WARNING, logger="runtime.retain"):
        record = RetainStore(path).load_record()
    assert record.state == first and record.source.name == "retain.json.bak"
    assert any("backup" in r.getMessage() for r in caplog.records)
    assert (tmp_path / "retain.json.corrupt-1").exists() and not path.exists()


def test_corrupt_main_never_replaces_a_good_backup(tmp_path):
    path = tmp_path / "retain.json"
    RetainStore(path).save(make_state(1))
    RetainStore(path).save(make_state(2))  # new store: main not validated -> no backup yet
    assert not path.with_name("retain.json.bak").exists()
    store = RetainStore(path)
    assert store.load() == make_state(2)
    store.save(make_state(3))  # main validated by load -> linked to .bak
    path.write_bytes(b"garbage")  # damaged behind the runtime's back
    RetainStore(path).save(make_state(4))  # this store never validated main: keeps .bak
    assert RetainStore(path.with_name("retain.json.bak"), backup=False).load() == make_state(2)
    assert RetainStore(path).load() == make_state(4)


def test_both_files_corrupt_is_a_cold_start(tmp_path):
    path = tmp_path / "retain.json"
    store = RetainStore(path)
    store.save(make_state(1))
    store.save(make_state(2))
    path.write_bytes(b"x")
    path.with_name("retain.json.bak").write_bytes(b"y")
    assert RetainStore(path).load() is None
    assert {"retain.json.corrupt-1", "retain.json.bak.corrupt-1"} <= set(files(tmp_path))


def test_leftover_temporary_files_are_removed_on_load(tmp_path):
    path = tmp_path / "retain.json"
    RetainStore(path).save(make_state(5))
    (tmp_path / ".retain.json.abc123.tmp").write_bytes(b'{"half')
    (tmp_path / "unrelated.tmp").write_bytes(b"keep")
    assert RetainStore(path).load() == make_state(5)
    assert files(tmp_path) == ["retain.json", "unrelated.tmp"]


@pytest.mark.parametrize("bad, exc, where", [
    ({"loops": {"A": {"sp": math.nan}}}, ValueError, "state['loops']['A']['sp']"),
    ({"loops": {"A": {"sp": math.inf}}}, ValueError, "state['loops']['A']['sp']"),
    ({"loops": {1: {}}}, TypeError, "state['loops']"),
    ({"x": [1, object()]}, TypeError, "state['x'][1]"),
])
def test_state_that_cannot_be_retained_is_refused_and_nothing_written(tmp_path, bad, exc,
                                                                       where):
    path = tmp_path / "retain.json"
    store = RetainStore(path)
    store.save(make_state(1))
    before = path.read_bytes()
    with pytest.raises(exc) as info:
        store.save(bad)
    assert where in str(info.value)
    assert path.read_bytes() == before
    assert files(tmp_path) == ["retain.json"]


def test_copy_state_is_deep_and_keeps_tuples():
    state = {"a": {"b": [1.0, (2, 3)]}}
    copy = copy_state(state)
    assert copy == state and copy["a"] is not state["a"] and copy["a"]["b"] is not state["a"]["b"]
    state["a"]["b"][0] = 9.0
    assert copy["a"]["b"][0] == 1.0


# -- counters, fsync per save, the background writer ------------------------------------

def test_store_counts_writes_and_fsyncs_and_a_save_may_skip_fsync(tmp_path, monkeypatch):
    calls = []
    real = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (calls.append(fd), real(fd))[1])
    store = RetainStore(tmp_path / "retain.json")
    store.save({"n": 1})                       # file and directory
    store.save({"n": 2}, fsync=False)          # atomic rename, no fsync
    assert (store.writes, store.fsyncs, len(calls)) == (2, 2, 2)
    assert RetainStore(tmp_path / "retain.json").load() == {"n": 2}
    never = RetainStore(tmp_path / "other.json", fsync=False)
    never.save({"n": 1})
    never.save({"n": 2}, fsync=True)           # an explicit fsync overrides the store's
    assert (never.writes, never.fsyncs, len(calls)) == (2, 2, 4)


def test_background_writer_keeps_the_fsync_of_a_superseded_state(tmp_path):
    store = RetainStore(tmp_path / "retain.json")
    writer = BackgroundWriter(store)
    gate = store._lock
    with gate:                                 # hold the writer back: states pile up
        writer.save({"n": 0}, fsync=False)     # taken by the thread, blocked on the lock
        deadline = time.monotonic() + 10.0
        while writer._pending is not None and time.monotonic() < deadline:
            time.sleep(0.001)
        writer.save({"n": 1})                  # durable...
        writer.save({"n": 2}, fsync=False)     # ...superseded by a state without fsync
    assert writer.flush(timeout=10.0)
    writer.close(timeout=10.0)
    assert RetainStore(tmp_path / "retain.json").load() == {"n": 2}
    assert writer.superseded == 1 and store.writes == 2
    assert store.fsyncs == 2                   # {"n": 2} was written with fsync


def test_background_writer_newest_state_wins(tmp_path):
    path = tmp_path / "retain.json"
    writer = BackgroundWriter(RetainStore(path))
    state = {"counter": 0}
    for k in range(1, 201):
        state["counter"] = k
        writer.save(state)  # the caller reuses its dict at once
    assert writer.flush(timeout=10.0)
    assert RetainStore(path).load() == {"counter": 200}
    assert writer.writes + writer.superseded == 200 and writer.writes >= 1
    assert writer.errors == 0
    assert writer.close(timeout=10.0)
    with pytest.raises(RuntimeError):
        writer.save(state)


def test_background_writer_reports_errors_and_goes_on(tmp_path):
    directory = tmp_path / "state"
    directory.mkdir()
    writer = BackgroundWriter(RetainStore(directory / "retain.json", fsync=False))
    directory.rmdir()
    writer.save({"counter": 1})
    assert writer.flush(timeout=10.0)
    assert writer.errors == 1 and isinstance(writer.last_error, OSError)
    directory.mkdir()
    writer.save({"counter": 2})
    assert writer.flush(timeout=10.0)
    assert RetainStore(directory / "retain.json").load() == {"counter": 2}
    writer.close(timeout=10.0)


# -- the real kill -------------------------------------------------------------------------

def _run_and_kill(path: Path, delay: float, extra: list[str]) -> tuple[int, int | None]:
    """Start the child, let it save for ``delay`` s after its start line, SIGKILL it.

    Returns the counter it loaded at start and the last counter it reported as completed
    (``None`` if it completed no save)."""
    proc = subprocess.Popen([sys.executable, str(CHILD), str(path), *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=REPO,
                            bufsize=0)  # unbuffered: readline must not swallow later lines
    try:
        first = proc.stdout.readline()
        assert first.startswith(b"start "), (first, proc.stderr.read())
        time.sleep(delay)
    finally:
        proc.send_signal(signal.SIGKILL)
        out, err = proc.communicate(timeout=10)
    assert proc.returncode == -signal.SIGKILL, err.decode(errors="replace")
    lines = out.split(b"\n")
    # every line that ends with a newline is complete (one os.write each, < PIPE_BUF)
    done = [int(x) for x in lines[:-1] if x]
    assert lines[-1] == b"", "a report line was split"
    assert done == list(range(int(first.split()[1]) + 1, int(first.split()[1]) + 1 + len(done)))
    return int(first.split()[1]), (done[-1] if done else None)


@pytest.mark.parametrize("extra", [[], ["--no-backup"]], ids=["backup", "no-backup"])
def test_sigkill_at_random_moments_never_leaves_a_bad_file(tmp_path, extra):
    """What can be asserted after ``kill -9``: let ``c`` be the last counter the child reported
    (it reports only after ``save`` returned, so the rename of ``c`` happened). The child then
    started saving ``c + 1`` and may have been killed before, during or after its rename, but it
    never starts ``c + 2`` before reporting ``c + 1``. So the file holds exactly
    ``make_state(c)`` or ``make_state(c + 1)``, complete, with a valid checksum; and the next
    run warm-starts from that value. With no report at all, ``c`` is the counter loaded at start
    (``0`` and no file on the very first run). Nothing is ever found corrupt."""
    rng = random.Random(20240611)
    path = tmp_path / "retain.json"
    in_flight = 0
    iterations = 30
    previous = None
    for i in range(iterations):
        delay = 0.0 if i % 6 == 0 else rng.uniform(0.0, 0.04)
        loaded, last_done = _run_and_kill(path, delay, extra)
        if previous is not None:
            assert loaded == previous, "the child warm-started from another value than we read"
        c = loaded if last_done is None else last_done
        record = RetainStore(path, backup="--no-backup" not in extra).load_record()
        if record is None:
            assert c == 0 and i == 0, "no state file although a save had completed"
            previous = 0
            continue
        assert record.source == path  # the main file itself, not a fallback
        n = record.state["counter"]
        assert n in (c, c + 1), (n, c)
        assert record.state == make_state(n)
        in_flight += n == c + 1
        backup = path.with_name("retain.json.bak")
        if backup.exists():
            b = RetainStore(backup, backup=False).load()
            assert b is not None and b == make_state(b["counter"])
            assert b["counter"] in (n - 1, n)
        previous = n
        leftovers = [p for p in files(tmp_path) if "corrupt" in p or p.endswith(".tmp")]
        assert leftovers == [], leftovers
    # not asserted (it depends on the timing), but shown with -s: kills that came after a
    # rename and before the child's report
    print(f"{iterations} kills, {in_flight} with the newer write already in place")
