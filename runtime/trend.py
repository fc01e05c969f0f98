"""Trend recorder: one CSV row per loop execution, rotating by size, read back exactly.

File format (UTF-8, ``\\n`` line ends, no quoting)::

    t,utc,loop,sp,pv,op,mode,quality,limited,fallback,pv_unit,op_unit
    0.0,2026-12-20T10:45:01.120Z,TIC101,50.0,49.87,31.2,AUTO,GOOD,0,,degC,%
    0.1,2026-12-20T10:45:01.220Z,TIC101,50.0,nan,0.0,AUTO,BAD,0,safe,degC,%

* ``t``: scan time, s (the executive's clock: virtual in lockstep, monotonic in real time). A
  run that appends to a trend with wall-clock times continues its time: its ``t`` is offset so
  that the gap between the two runs' rows is the wall-clock gap (a restart does not start the
  trend at 0 again);
* ``utc``: wall-clock time of the scan, ISO 8601 in UTC (the ``Z``), millisecond resolution;
  empty in lockstep runs (virtual time has no wall clock, and a trend must be the same bit for
  bit whenever it is run);
* ``sp``, ``pv``: set point and process value in the loop's PV unit (``pv_unit``); ``op``:
  applied output in its OP unit (``op_unit``); a unit is empty when the configuration gives
  none;
* floats are written with ``repr`` (the shortest string that reads back to the same double), so
  :func:`read_trend` returns bit-identical values and two lockstep runs that compute the same
  numbers write byte-identical files. ``nan`` for NaN (a BAD PV), ``inf``/``-inf`` for
  infinities (kept rather than folded into ``nan`` so nothing is lost);
* ``mode`` and ``quality``: labels, the ``name`` of an enum member (``AUTO``, ``GOOD``) or the
  string given; ``limited``: ``1`` when the output was held at a limit, else ``0``;
  ``fallback``: the bad-PV fallback latched (``hold``, ``safe``, or ``manual`` when
  ``bad_pv_action: manual`` shed the loop to MANUAL), empty in normal control.

Loop names, labels and units must not contain ``,``, ``"``, CR or LF (``ValueError`` naming the
value at its first use): rows are then valid CSV without quoting, and the per-row cost stays a
single f-string. Any CSV reader (spreadsheets, pandas) reads the files. Files of the first
format (without ``utc`` and the units) are read too.

Rotation works like :class:`logging.handlers.RotatingFileHandler` (Python standard library): when
the next row would make ``trend.csv`` larger than ``max_bytes``, it becomes ``trend.csv.1``,
``trend.csv.1`` becomes ``trend.csv.2`` ..., up to ``trend.csv.<backups>`` (the oldest is
deleted), and a new ``trend.csv`` starts with the header. A row is never split across files.
``max_bytes=0`` never rotates.

Rows are buffered in memory and written with one ``write`` per ``buffer_bytes`` (and by
:meth:`TrendRecorder.flush`, :meth:`~TrendRecorder.close`, or every ``flush_every_s`` of scan
time). No fsync: a trend is a record for people, not state to restart from. A process killed
mid-write leaves at most one partial last row; the recorder cuts it off when it reopens the file
(``append=True``) and :func:`read_trend` ignores it.
"""

from __future__ import annotations

import csv
import logging
import math
import os
from datetime import datetime
from pathlib import Path

__all__ = ["COLUMNS", "HEADER", "NAN", "TrendRecorder", "read_trend", "trend_files"]

log = logging.getLogger(__name__)

COLUMNS = ("t", "utc", "loop", "sp", "pv", "op", "mode", "quality", "limited", "fallback",
           "pv_unit", "op_unit")
HEADER = ",".join(COLUMNS) + "\n"
REQUIRED = ("t", "loop", "sp", "pv", "op", "mode", "quality", "limited")
"""The columns of the first format, which every trend has; ``utc``, ``fallback`` and the units
may be missing (read as empty)."""
FLOAT_COLUMNS = ("t", "sp", "pv", "op")

NAN = math.nan
"""The one NaN object :func:`read_trend` returns for every ``nan`` field. Python's list ``==``
compares identity before value, so two trends read back with NaN at the same places compare
equal (``nan == nan`` is false for distinct float objects)."""

_FORBIDDEN = frozenset(',"\r\n')


def _checked_label(value, what: str, empty: bool = False) -> tuple[str, int]:
    """``(text, extra UTF-8 bytes beyond len(text))`` for a loop name, a label or (``empty``
    allowed) a unit."""
    text = value if isinstance(value, str) else getattr(value, "name", None)
    if not isinstance(text, str):
        text = str(value)
    if (not text and not empty) or _FORBIDDEN.intersection(text):
        raise ValueError(f"{what} {value!r} cannot be trended: it must be "
                         f"{'' if empty else 'non-empty and '}contain no comma, double quote, "
                         "CR or LF")
    return text, len(text.encode("utf-8")) - len(text)


def _epoch(utc: str) -> float | None:
    """Seconds since the Unix epoch of a ``utc`` field; ``None`` when empty or unreadable."""
    if not utc:
        return None
    try:
        return datetime.fromisoformat(utc).timestamp()
    except ValueError:
        return None


class TrendRecorder:
    """Appends trend rows to ``path`` (see the module docstring for the format).

    Parameters
    ----------
    path:
        The current trend file, e.g. ``trend.csv``; rotated files are ``trend.csv.1`` ... .
    max_bytes:
        Size (bytes) above which the file rotates; ``0`` never rotates. Default 10 MiB.
    backups:
        Number of rotated files kept (>= 1 when ``max_bytes`` > 0).
    buffer_bytes:
        Rows are written to the file once this many bytes are buffered (default 64 KiB).
    flush_every_s:
        Also flush when the ``t`` of a row is this many seconds past the last flush (scan time,
        so a slow real-time loop still reaches the disk; ``None``: only by size or call).
    append:
        Continue an existing ``path`` (default; a restart extends the same trend). With
        ``False`` an existing file is rotated away first, so a run starts a file of its own.
        An existing file that does not begin with the header is always rotated away.

    Write errors (disk full...) never raise into the scan: they are logged, the rows of the
    failed write are dropped and counted in :attr:`dropped_rows`.
    """

    def __init__(self, path: str | os.PathLike, max_bytes: int = 10 * 1024 * 1024,
                 backups: int = 5, *, buffer_bytes: int = 64 * 1024,
                 flush_every_s: float | None = None, append: bool = True) -> None:
        self.path = Path(path)
        if int(max_bytes) != max_bytes or max_bytes < 0:
            raise ValueError(f"max_bytes must be an integer >= 0, got {max_bytes!r}")
        if int(backups) != backups or backups < 0 or (max_bytes > 0 and backups < 1):
            raise ValueError(f"backups must be an integer >= 1 when max_bytes > 0, got "
                             f"{backups!r}")
        if max_bytes and max_bytes <= len(HEADER):
            raise ValueError(f"max_bytes must exceed the header size {len(HEADER)}, got "
                             f"{max_bytes!r}")
        if int(buffer_bytes) != buffer_bytes or buffer_bytes < 0:
            raise ValueError(f"buffer_bytes must be an integer >= 0, got {buffer_bytes!r}")
        if flush_every_s is not None and not (math.isfinite(flush_every_s)
                                              and flush_every_s > 0):
            raise ValueError(f"flush_every_s must be a finite number > 0 or None, got "
                             f"{flush_every_s!r}")
        self.max_bytes = int(max_bytes)
        self.backups = int(backups)
        self.buffer_bytes = int(buffer_bytes)
        self.flush_every_s = flush_every_s
        self._names: dict = {}
        self._labels: dict = {}
        self._buf: list[str] = []
        self._pending = 0  # bytes in _buf
        self._next_flush_t = math.inf if flush_every_s is None else -math.inf
        self.rows = 0
        self.dropped_rows = 0
        self.errors = 0
        self._file = None
        self._size = 0
        self._last: tuple[float, float | None] | None = None   # (t, utc epoch) of the file
        self._t_offset: float | None = None                    # decided at the first row
        self._open(append)

    # -- file handling ---------------------------------------------------------------------

    def _open(self, append: bool) -> None:
        header = HEADER.encode()
        if self.path.exists() and self.path.stat().st_size > 0:
            with open(self.path, "rb") as f:
                first = f.read(len(header))
            if not append or first != header:
                if first != header:
                    log.warning("trend file %s does not start with the trend header; "
                                "rotated away", self.path)
                self._rotate_files()
            else:
                _cut_partial_last_line(self.path)
                self._last = _last_row_time(self.path)
        self._file = open(self.path, "ab", buffering=0)
        self._size = self._file.seek(0, os.SEEK_END)
        if self._size == 0:
            self._file.write(header)
            self._size = len(header)

    def _rotate_files(self) -> None:
        """Shift ``path`` -> ``path.1`` -> ... -> ``path.<backups>`` (dropping the oldest)."""
        if self.backups == 0:  # max_bytes == 0 and an unusable existing file: keep it aside
            self.backups = 1
        for i in range(self.backups - 1, 0, -1):
            src = self.path.with_name(f"{self.path.name}.{i}")
            if src.exists():
                os.replace(src, self.path.with_name(f"{self.path.name}.{i + 1}"))
        if self.path.exists():
            os.replace(self.path, self.path.with_name(f"{self.path.name}.1"))

    def _rollover(self) -> None:
        self._file.close()
        self._rotate_files()
        self._file = open(self.path, "ab", buffering=0)
        self._file.write(HEADER.encode())
        self._size = len(HEADER)

    def _write_buffer(self) -> None:
        if not self._buf:
            return
        data = "".join(self._buf).encode("utf-8")
        n = len(self._buf)
        self._buf.clear()
        self._pending = 0
        try:
            self._file.write(data)
            self._size += len(data)
        except OSError as exc:
            self.errors += 1
            self.dropped_rows += n
            log.error("trend %s: write failed (%s); %d rows dropped", self.path, exc, n)

    # -- public ----------------------------------------------------------------------------

    def record(self, t: float, loop, sp: float, pv: float, op: float, mode, quality,
               limited: bool, *, utc: str = "", fallback: str = "", pv_unit: str = "",
               op_unit: str = "") -> None:
        """Append one row: scan time ``t`` (s), loop name, SP and PV (PV units), OP (OP units),
        ``mode`` and ``quality`` (enum member or str), ``limited`` (truthy when held at a
        limit), the scan's wall-clock ``utc`` (ISO 8601 with ``Z``, or empty), the latched
        ``fallback`` (or empty) and the loop's units. Values are converted with ``float`` (numpy scalars are accepted)."""
        if self._file is None:
            raise ValueError(f"trend {self.path} is closed")
        entry = self._names.get(loop)
        if entry is None:
            entry = self._names[loop] = _checked_label(loop, "loop name")
        m = self._labels.get(mode)
        if m is None:
            m = self._labels[mode] = _checked_label(mode, "mode")
        q = self._labels.get(quality)
        if q is None:
            q = self._labels[quality] = _checked_label(quality, "quality")
        units = self._labels.get((fallback, pv_unit, op_unit))
        if units is None:
            f = _checked_label(fallback, "fallback", empty=True)
            a = _checked_label(pv_unit, "unit", empty=True)
            b = _checked_label(op_unit, "unit", empty=True)
            units = self._labels[(fallback, pv_unit, op_unit)] = (f"{f[0]},{a[0]},{b[0]}",
                                                                  f[1] + a[1] + b[1])
        if self._t_offset is None:
            self._t_offset = self._continue_at(float(t), utc)
        t = float(t) + self._t_offset
        row = (f"{t!r},{utc},{entry[0]},{float(sp)!r},{float(pv)!r},{float(op)!r},"
               f"{m[0]},{q[0]},{'1' if limited else '0'},{units[0]}\n")
        n = len(row) + entry[1] + m[1] + q[1] + units[1]
        if self.max_bytes and self._size + self._pending + n > self.max_bytes \
                and self._size + self._pending > len(HEADER):
            self._write_buffer()
            self._rollover()
        self._buf.append(row)
        self._pending += n
        self.rows += 1
        if self._pending >= self.buffer_bytes or t >= self._next_flush_t:
            self._write_buffer()
            if self.flush_every_s is not None:
                self._next_flush_t = t + self.flush_every_s

    def _continue_at(self, t: float, utc: str) -> float:
        """The offset of this run's ``t``: 0 for a new file or without wall-clock times on
        either side; else such that the gap after the file's last row is the wall-clock gap."""
        if self._last is None:
            return 0.0
        last_t, last_epoch = self._last
        now = _epoch(utc)
        if last_epoch is None or now is None:
            return 0.0
        return last_t + max(now - last_epoch, 0.0) - t

    def flush(self) -> None:
        """Write the buffered rows to the file (no fsync)."""
        if self._file is not None:
            self._write_buffer()

    def close(self) -> None:
        """Flush and close; further :meth:`record` calls raise ``ValueError``. Idempotent."""
        if self._file is not None:
            self._write_buffer()
            self._file.close()
            self._file = None

    def __enter__(self) -> TrendRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _cut_partial_last_line(path: Path) -> None:
    """Truncate ``path`` after its last newline (the remains of a write cut by a kill)."""
    with open(path, "r+b") as f:
        end = f.seek(0, os.SEEK_END)
        pos = end
        while pos > 0:
            step = min(4096, pos)
            f.seek(pos - step)
            chunk = f.read(step)
            i = chunk.rfind(b"\n")
            if i >= 0:
                cut = pos - step + i + 1
                if cut != end:
                    log.warning("trend %s: removed a partial last row (%d bytes)", path,
                                end - cut)
                    f.truncate(cut)
                return
            pos -= step
        f.truncate(0)


def _last_row_time(path: Path) -> tuple[float, float | None] | None:
    """``(t, utc epoch or None)`` of the last row of a trend file, ``None`` without rows."""
    with open(path, "rb") as f:
        end = f.seek(0, os.SEEK_END)
        f.seek(max(0, end - 4096))
        lines = f.read().decode("utf-8", "replace").splitlines()
    if len(lines) < 2 and end <= 4096:       # the header only
        return None
    fields = lines[-1].split(",") if lines else []
    header = HEADER.strip().split(",")
    if len(fields) != len(header):
        return None
    try:
        return float(fields[0]), _epoch(fields[1])
    except ValueError:
        return None


def trend_files(path: str | os.PathLike) -> list[Path]:
    """``path`` and its rotated files that exist, oldest first (``path.N`` ... ``path.1``,
    ``path``)."""
    path = Path(path)
    rotated = []
    for p in path.parent.glob(path.name + ".*"):
        suffix = p.name[len(path.name) + 1:]
        if suffix.isdigit():
            rotated.append((int(suffix), p))
    out = [p for _, p in sorted(rotated, reverse=True)]
    if path.exists():
        out.append(path)
    return out


def read_trend(path: str | os.PathLike, *, include_rotated: bool = False
               ) -> dict[str, dict[str, list]]:
    """Read a trend back: ``{loop: {column: list}}`` for the columns ``t``, ``sp``, ``pv``,
    ``op`` (floats, bit-identical to what was recorded; NaN as :data:`NAN`), ``utc``,
    ``mode``, ``quality``, ``fallback``, ``pv_unit``, ``op_unit`` (str) and ``limited``
    (bool), loops in
    order of first appearance.

    ``include_rotated`` reads the rotated files too, oldest first, as one trend.
    ``FileNotFoundError`` for a missing file; ``ValueError`` (with ``file:line``) for a file
    without the required columns or with a malformed row. Extra columns are ignored; a partial
    last line (a write cut short) is ignored with a warning.
    """
    path = Path(path)
    paths = trend_files(path) if include_rotated else [path]
    if not paths or (not include_rotated and not path.exists()):
        raise FileNotFoundError(2, "no such trend file", str(path))
    out: dict[str, dict[str, list]] = {}
    for p in paths:
        _read_one(p, out)
    return out


def _read_one(path: Path, out: dict[str, dict[str, list]]) -> None:
    with open(path, encoding="utf-8", newline="") as f:
        text = f.read()
    if text and not text.endswith("\n"):
        cut = text.rfind("\n") + 1
        log.warning("trend %s: ignoring a partial last line (%d characters)", path,
                    len(text) - cut)
        text = text[:cut]
    reader = csv.reader(text.splitlines())
    header = next(reader, None)
    if header is None:
        raise ValueError(f"{path}: empty file, expected the header {HEADER.strip()!r}")
    header = [h.strip() for h in header]
    missing = [c for c in REQUIRED if c not in header]
    if missing:
        raise ValueError(f"{path}:1: missing column(s) {', '.join(missing)}; a trend needs "
                         f"the columns {HEADER.strip()}")
    i_t, i_loop, i_sp, i_pv, i_op, i_mode, i_q, i_lim = (header.index(c) for c in REQUIRED)
    optional = [(c, header.index(c) if c in header else None)
                for c in ("utc", "fallback", "pv_unit", "op_unit")]
    width = len(header)
    for lineno, row in enumerate(reader, start=2):
        if not row:
            continue
        if len(row) != width:
            raise ValueError(f"{path}:{lineno}: expected {width} fields, got {len(row)}")
        try:
            t, sp, pv, op = (_float(row[i]) for i in (i_t, i_sp, i_pv, i_op))
        except ValueError as exc:
            raise ValueError(f"{path}:{lineno}: {exc}") from None
        lim = row[i_lim].strip()
        if lim not in ("0", "1"):
            raise ValueError(f"{path}:{lineno}: limited must be 0 or 1, got {lim!r}")
        cols = out.get(row[i_loop])
        if cols is None:
            cols = out[row[i_loop]] = {c: [] for c in COLUMNS if c != "loop"}
        cols["t"].append(t)
        cols["sp"].append(sp)
        cols["pv"].append(pv)
        cols["op"].append(op)
        cols["mode"].append(row[i_mode])
        cols["quality"].append(row[i_q])
        cols["limited"].append(lim == "1")
        for c, i in optional:
            cols[c].append("" if i is None else row[i])


def _float(text: str) -> float:
    v = float(text)
    return NAN if v != v else v
