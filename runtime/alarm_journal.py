"""The alarm journal: every alarm event, with its wall-clock time, in a file that survives
restarts (ISA-18.2's alarm history).

File format: JSON lines (UTF-8), one event per line, appended; rotated by size like the trend
(``alarms.jsonl`` -> ``alarms.jsonl.1`` -> ... ``.<backups>``)::

    {"utc": "2026-12-20T10:45:01.120Z", "t": 12.3, "source": "TIC101", "alarm": "pv_high",
     "kind": "active", "active": true, "priority": "medium", "message": "85.2 > 85",
     "by": ""}

``utc``: wall clock when the scan raised it (ISO 8601, UTC); ``t``: scan time (s); ``kind``:
``active``, ``cleared``, ``acknowledged``, ``shelved``, ``unshelved``, ``suppressed``,
``unsuppressed``; ``by``: the command's source for an operator's action.

The scan thread only appends the event to a queue (:class:`JournalEvents` is the executive's
event list); a writer thread formats, writes, flushes and fsyncs each batch, so a journal on a
slow disk never holds a scan. A write error is logged (once a minute) and counted; the events
of a failed write are counted as ``dropped``, never raised into the scan. A process killed
mid-write leaves at most one partial last line, which :func:`read_journal` skips.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import threading
import time
from collections import deque
from datetime import datetime, timezone
from pathlib import Path

from runtime.alarms import AlarmEvent

log = logging.getLogger("runtime.alarm_journal")

__all__ = ["AlarmJournal", "JournalEvents", "read_journal"]

_STOP = object()


def _utc(epoch: float) -> str:
    return datetime.fromtimestamp(epoch, timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z"


class AlarmJournal:
    """Appends alarm events to ``path`` from a writer thread; :meth:`close` drains and stops.

    Args:
        path: the journal file (its directory must exist).
        max_bytes: size above which it rotates (0: never).
        backups: rotated files kept.
    """

    def __init__(self, path: str | os.PathLike, *, max_bytes: int = 10 * 1024 * 1024,
                 backups: int = 5):
        self.path = Path(path)
        if not self.path.parent.is_dir():
            raise FileNotFoundError(f"alarm journal {self.path}: no directory "
                                    f"{self.path.parent}")
        self.max_bytes, self.backups = int(max_bytes), int(backups)
        self.written = self.dropped = self.errors = 0
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._last_error_log = -1e9
        self._thread = threading.Thread(target=self._run, name="alarm-journal", daemon=True)
        self._thread.start()

    def put(self, ev: AlarmEvent) -> None:
        """From the scan thread: queue ``ev`` with the wall clock now."""
        self._queue.put((time.time(), ev))

    def close(self, timeout: float = 5.0) -> None:
        self._queue.put(_STOP)
        self._thread.join(timeout)

    # -- the writer thread --------------------------------------------------------------------
    def _run(self) -> None:
        stop = False
        while not stop:
            batch = [self._queue.get()]
            while True:                       # what else is there, without waiting
                try:
                    batch.append(self._queue.get_nowait())
                except queue.Empty:
                    break
            stop = any(item is _STOP for item in batch)
            lines = [self._line(*item) for item in batch if item is not _STOP]
            if lines:
                self._write(lines)

    @staticmethod
    def _line(epoch: float, ev: AlarmEvent) -> str:
        return json.dumps({"utc": _utc(epoch), **ev.to_dict(), "t": ev.time},
                          separators=(",", ":"), allow_nan=False, default=str) + "\n"

    def _write(self, lines: list[str]) -> None:
        """Append ``lines``, rotating before a line that would take the file over
        ``max_bytes`` (a line is never split across files); flush and fsync each file."""
        try:
            size = self.path.stat().st_size if self.path.exists() else 0
            chunk: list[bytes] = []
            for line in lines:
                data = line.encode("utf-8")
                if self.max_bytes and size and size + len(data) > self.max_bytes:
                    self._append(chunk)
                    chunk, size = [], 0
                    self._rotate()
                chunk.append(data)
                size += len(data)
            self._append(chunk)
            self.written += len(lines)
        except OSError as exc:
            self.errors += 1
            self.dropped += len(lines)
            now = time.monotonic()
            if now - self._last_error_log >= 60.0:
                self._last_error_log = now
                log.error("alarm journal %s: write failed (%s); %d event(s) dropped so far",
                          self.path, exc, self.dropped)

    def _append(self, chunk: list[bytes]) -> None:
        if chunk:
            with open(self.path, "ab") as f:
                f.write(b"".join(chunk))
                f.flush()
                os.fsync(f.fileno())

    def _rotate(self) -> None:
        for i in range(self.backups - 1, 0, -1):
            src = self.path.with_name(f"{self.path.name}.{i}")
            if src.exists():
                os.replace(src, self.path.with_name(f"{self.path.name}.{i + 1}"))
        if self.backups:
            os.replace(self.path, self.path.with_name(f"{self.path.name}.1"))
        else:
            self.path.unlink()


class JournalEvents(deque):
    """The executive's bounded event list that also hands every event to ``journal``."""

    def __init__(self, journal: AlarmJournal, maxlen: int = 1000):
        super().__init__(maxlen=maxlen)
        self.journal = journal

    def append(self, ev) -> None:
        super().append(ev)
        self.journal.put(ev)


def read_journal(path: str | os.PathLike, *, include_rotated: bool = True) -> list[dict]:
    """The events of a journal, oldest first (its rotated files too); a partial last line
    (a write cut short by a kill) is skipped. ``FileNotFoundError`` when there is none."""
    path = Path(path)
    files = []
    if include_rotated:
        rotated = sorted((int(p.name.rsplit(".", 1)[1]), p)
                         for p in path.parent.glob(path.name + ".*")
                         if p.name.rsplit(".", 1)[1].isdigit())
        files = [p for _, p in reversed(rotated)]
    if path.exists():
        files.append(path)
    if not files:
        raise FileNotFoundError(2, "no alarm journal", str(path))
    out = []
    for p in files:
        with open(p, encoding="utf-8", errors="replace") as f:
            for line in f:
                if not line.endswith("\n"):
                    continue                  # cut by a kill
                try:
                    out.append(json.loads(line))
                except ValueError:
                    log.warning("alarm journal %s: skipped an unreadable line", p)
    return out
