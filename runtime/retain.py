"""Retained state of the runtime: an atomic, checksummed JSON file and the policy that writes it.

What is retained is the caller's business (the scan executive builds it); the convention is::

    {"loops": {"TIC101": {"mode": "AUTO",        # MANUAL | AUTO | CASCADE
                          "sp": 52.5,            # set point, PV engineering units
                          "manual_op": 31.0,     # last manual output, OP units (usually %)
                          "tuning": {"lam": 0.1, "kd": 0.9}},
               ...}}

Any JSON-able dict is accepted: keys ``str``; values ``dict``, ``list``, ``tuple`` (stored as
lists), ``str``, ``int``, finite ``float``, ``bool``, ``None``. A non-finite float or another
type is a bug of the caller and raises ``ValueError`` / ``TypeError`` naming the offending
path (e.g. ``state['loops']['TIC101']['sp']``) instead of writing something that could not be
restored.

File format (version 1): one line of canonical JSON (below) and a newline; pretty-printed::

    {
     "format": "smc-runtime/retain",
     "sha256": "<hex SHA-256 of the canonical JSON of the object without 'sha256'>",
     "state": {...},
     "version": 1,
     "written_at": 1718000000.25
    }

(``python -m json.tool FILE`` shows it so.)
*Canonical JSON* is ``json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=True,
allow_nan=False)``. Floats are written with ``repr`` (shortest round-trip form), so a loaded
state equals the saved one bit for bit, and re-serialising the parsed object reproduces the
checksummed text exactly. ``written_at`` is seconds since the Unix epoch from the store's
``clock`` (default :func:`time.time`: it tells the operator how old a warm start is; pass a
virtual clock for byte-identical files in lockstep runs).

Write protocol (:meth:`RetainStore.save`): temporary file ``.<name>.<random>.tmp`` in the same
directory, write, ``flush``, ``os.fsync``; if a backup is kept, the current file (known good)
is hard-linked to ``<name>.bak`` (through a temporary name and ``os.replace``, so ``.bak`` is
never half-written either); ``os.replace(tmp, path)``; ``fsync`` of the directory so the
renames survive a power loss. ``rename`` is atomic in POSIX: at every instant the path names
either the old complete file or the new complete file, so a ``kill -9`` at any moment never
leaves a half-written state file; the fsyncs add durability across power loss / kernel crash
(what the kill test cannot exercise; see ``docs/retain-and-trend.md``).

Load protocol (:meth:`RetainStore.load`): missing file -> ``None`` (cold start). A file that
cannot be parsed, has the wrong ``format``/``version``, or fails the checksum (truncated,
garbage, hand-edited) is renamed aside to ``<name>.corrupt-<n>`` (smallest free ``n``), an
ERROR is logged naming both files and the reason, and the backup ``<name>.bak`` is tried the
same way; if no file is good, ``None`` (cold start). A bad file never raises into the caller;
an I/O error other than "not found" (permission denied, EIO) raises :class:`RetainError`
because it is an installation problem to report at start-up, not a reason to forget the state.
Leftover temporary files of an interrupted save are removed.

*When* to save is the caller's business: the runtime's rules (on a change of an operator
setting, rate-limited, the automatic output at a low rate without fsync) are in
:class:`runtime.housekeeping.RetainHook`. :class:`BackgroundWriter` moves writes off the scan
thread: one writer thread, the newest state wins. :attr:`RetainStore.writes` and
:attr:`RetainStore.fsyncs` count what reached the file system.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

__all__ = [
    "FORMAT",
    "VERSION",
    "BackgroundWriter",
    "RetainError",
    "RetainRecord",
    "RetainStore",
    "copy_state",
]

log = logging.getLogger(__name__)

FORMAT = "smc-runtime/retain"
"""Value of the ``format`` member: tells a retained-state file from any other JSON file."""

VERSION = 1
"""Format version written; a file with another version is treated as corrupt (cold start)."""

MAX_FILE_BYTES = 16 * 1024 * 1024
"""A retained-state file larger than this is not read (it cannot be ours): corrupt."""

_TMP_SUFFIX = ".tmp"
_FORMAT_MEMBER = b'{"format":"%s",' % FORMAT.encode()


class RetainError(OSError):
    """The retained-state file exists but cannot be read or written (permissions, I/O error)."""


@dataclass(frozen=True)
class RetainRecord:
    """A validated retained-state file: the state, when it was written, and which file it was."""

    state: dict
    written_at: float
    """Seconds since the Unix epoch (the store's ``clock`` at save time)."""
    version: int
    source: Path
    """The file the state came from: the main file, or its ``.bak`` after a fallback."""


def _canonical(obj: Any) -> bytes:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=True,
                      allow_nan=False).encode("ascii")


class _Unretainable(Exception):
    """Internal: a value that cannot be retained; ``path`` is filled in while unwinding."""

    def __init__(self, exc_type: type, message: str) -> None:
        super().__init__(message)
        self.exc_type, self.message, self.path = exc_type, message, []


def _copy(value: Any) -> Any:
    # The path of a bad value is built only on the error path (try is free in 3.11+).
    t = type(value)
    if t is float:
        if not math.isfinite(value):
            raise _Unretainable(ValueError, f"is {value!r}: a retained value must be finite")
        return value
    if t is str or t is int or t is bool or value is None:
        return value
    if t is dict:
        out = {}
        for k, v in value.items():
            if type(k) is not str:
                raise _Unretainable(TypeError, f"has key {k!r} of type {type(k).__name__}: "
                                    "retained dict keys must be str")
            try:
                out[k] = _copy(v)
            except _Unretainable as bad:
                bad.path.append(f"[{k!r}]")
                raise
        return out
    if t is list or t is tuple:
        items = []
        for i, v in enumerate(value):
            try:
                items.append(_copy(v))
            except _Unretainable as bad:
                bad.path.append(f"[{i}]")
                raise
        return items if t is list else tuple(items)
    raise _Unretainable(TypeError, f"is of type {t.__name__}: retained values must be dict, "
                        "list, tuple, str, int, float, bool or None")


def copy_state(state: dict) -> dict:
    """A deep copy of ``state`` that the caller may no longer mutate, checked to be JSON-able.

    ``ValueError`` for a non-finite float, ``TypeError`` for another type or a non-``str`` key,
    each naming the path of the value. Tuples stay tuples (so the copy compares equal to the
    original); they are stored as JSON lists and load as lists.
    """
    if type(state) is not dict:
        raise TypeError(f"state must be a dict, got {type(state).__name__}")
    try:
        return _copy(state)
    except _Unretainable as bad:
        where = "state" + "".join(reversed(bad.path))
        raise bad.exc_type(f"{where} {bad.message}") from None


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError as exc:  # pragma: no cover - platform without directory fds
        log.debug("cannot open %s to fsync it: %s", directory, exc)
        return
    try:
        os.fsync(fd)
    except OSError as exc:  # pragma: no cover - file systems that refuse fsync on a directory
        log.debug("fsync of directory %s refused: %s", directory, exc)
    finally:
        os.close(fd)


class _Corrupt(Exception):
    """Internal: the file is not a valid retained-state file (the message says why)."""


class RetainStore:
    """Atomic, checksummed retained-state file at ``path``.

    Parameters
    ----------
    path:
        The state file, e.g. ``/var/lib/smc-runtime/retained.json``. Its directory must exist.
    backup:
        Keep the previous good file as ``<path>.bak`` and fall back to it when the main file is
        corrupt (a hand edit gone wrong, a file system that lost the new file's data after a
        power cut despite the fsyncs). Costs one ``link`` + ``rename`` per save.
    fsync:
        ``fsync`` the data and the directory (default). ``False`` keeps the atomicity against a
        process kill but gives up durability across power loss; only for tests and benchmarks.
        One :meth:`save` may override it (``save(..., fsync=False)``: the runtime's output-only
        saves).
    clock:
        Source of ``written_at`` (seconds since the epoch); default :func:`time.time`.

    ``save`` is serialised by a lock, so two threads of one process never write at once. The
    store does not lock against another *process* using the same path: give every runtime its
    own file.

    Counters (since construction): :attr:`writes`, files written (completed saves);
    :attr:`fsyncs`, ``fsync`` calls made by saves (two per synced save: the file and its
    directory).
    """

    def __init__(self, path: str | os.PathLike, *, backup: bool = True, fsync: bool = True,
                 clock: Callable[[], float] = time.time) -> None:
        self.path = Path(path)
        if not self.path.name:
            raise ValueError(f"path must name a file, got {str(path)!r}")
        self.directory = self.path.parent if str(self.path.parent) else Path(".")
        if not self.directory.is_dir():
            raise ValueError(f"path: directory {str(self.directory)!r} of the retained-state "
                             "file does not exist")
        self.backup_path = self.path.with_name(self.path.name + ".bak")
        self.backup = bool(backup)
        self.fsync = bool(fsync)
        self.clock = clock
        self._lock = threading.Lock()
        # True when the main file is known to be a good file (we wrote it, or validated it):
        # only then is it linked to ``.bak``, so a corrupt file never replaces a good backup.
        self._main_good = False
        self._link_warned = False
        self.last_record: RetainRecord | None = None
        """The record returned by the last successful :meth:`load_record`."""
        self.writes = 0
        self.fsyncs = 0

    # -- writing ---------------------------------------------------------------------------

    def encode(self, state: dict, written_at: float | None = None, *,
               checked: bool = False) -> bytes:
        """The complete file content for ``state``: canonical JSON with the checksum.

        ``state`` is checked like :func:`copy_state` unless ``checked`` says it came from it.
        """
        if not checked:
            copy_state(state)  # type/finiteness check with the path of the bad value
        t = float(self.clock() if written_at is None else written_at)
        body = _canonical({"format": FORMAT, "version": VERSION, "written_at": t,
                           "state": state})
        # keys sorted: "format" < "sha256" < "state" < ...; the "format" member is constant,
        # so the checksum is spliced in after it instead of serialising everything twice.
        digest = hashlib.sha256(body).hexdigest()
        head = len(_FORMAT_MEMBER)
        assert body[:head] == _FORMAT_MEMBER
        return b"%s\"sha256\":\"%s\",%s\n" % (body[:head], digest.encode(), body[head:])

    def save(self, state: dict, *, written_at: float | None = None,
             checked: bool = False, fsync: bool | None = None) -> None:
        """Write ``state`` atomically (see the module docstring); returns once it is on disk
        (in the page cache only, without fsync).

        ``ValueError``/``TypeError`` for a state that cannot be retained (nothing is written);
        ``OSError`` if the file system refuses (the previous file is left untouched).
        ``checked=True`` skips the check for a state returned by :func:`copy_state`.
        ``fsync`` overrides the store's ``fsync`` for this save (``None``: the store's).
        """
        data = self.encode(state, written_at, checked=checked)
        sync = self.fsync if fsync is None else bool(fsync)
        with self._lock:
            fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=_TMP_SUFFIX,
                                       dir=self.directory)
            try:
                with os.fdopen(fd, "wb") as f:
                    f.write(data)
                    f.flush()
                    if sync:
                        os.fsync(f.fileno())
                        self.fsyncs += 1
                if self.backup and self._main_good:
                    self._link_backup()
                os.replace(tmp, self.path)
            except BaseException:
                try:
                    os.unlink(tmp)
                except OSError:
                    pass
                raise
            self._main_good = True
            self.writes += 1
            if sync:
                _fsync_dir(self.directory)
                self.fsyncs += 1

    def _link_backup(self) -> None:
        tmp = self.directory / f".{self.path.name}.bak{os.getpid()}{_TMP_SUFFIX}"
        try:
            try:
                os.unlink(tmp)
            except FileNotFoundError:
                pass
            os.link(self.path, tmp)
            os.replace(tmp, self.backup_path)
        except OSError as exc:
            if not self._link_warned:
                log.warning("retained state: cannot keep backup %s (%s); continuing without",
                            self.backup_path, exc)
                self._link_warned = True

    # -- reading ---------------------------------------------------------------------------

    def load(self) -> dict | None:
        """The retained state, or ``None`` for a cold start (no good file). See the module doc."""
        record = self.load_record()
        return None if record is None else record.state

    def load_record(self) -> RetainRecord | None:
        """Like :meth:`load`, with ``written_at``, ``version`` and the file used."""
        with self._lock:
            self._remove_temporaries()
            self._main_good = False
            record = self._read_valid(self.path)
            if record is not None:
                self._main_good = True
            elif self.backup:
                record = self._read_valid(self.backup_path)
                if record is not None:
                    log.warning("retained state: warm start from backup %s written at %s",
                                self.backup_path, _when(record.written_at))
            self.last_record = record
            return record

    def peek(self) -> RetainRecord | None:
        """What :meth:`load_record` would return, read only: no temporary removed, no corrupt
        file renamed aside, :attr:`last_record` unchanged (``smcrt run --check-restart``).
        :class:`RetainError` when a file exists but cannot be read."""
        for path in (self.path, self.backup_path) if self.backup else (self.path,):
            try:
                return self._parse(path)
            except (FileNotFoundError, _Corrupt):
                continue
            except OSError as exc:
                raise RetainError(exc.errno, f"cannot read retained state file: {exc.strerror}",
                                  str(path)) from exc
        return None

    def _read_valid(self, path: Path) -> RetainRecord | None:
        try:
            record = self._parse(path)
        except FileNotFoundError:
            return None
        except _Corrupt as exc:
            aside = self._move_aside(path)
            log.error("retained state file %s is corrupt (%s); renamed to %s", path, exc,
                      aside if aside is not None else "<could not rename>")
            return None
        except OSError as exc:
            raise RetainError(exc.errno, f"cannot read retained state file: {exc.strerror}",
                              str(path)) from exc
        return record

    @staticmethod
    def _parse(path: Path) -> RetainRecord:
        with open(path, "rb") as f:
            data = f.read(MAX_FILE_BYTES + 1)
        if len(data) > MAX_FILE_BYTES:
            raise _Corrupt(f"larger than {MAX_FILE_BYTES} bytes")
        if not data:
            raise _Corrupt("empty file")
        try:
            obj = json.loads(data.decode("utf-8"))
        except (ValueError, RecursionError) as exc:  # UnicodeDecodeError is a ValueError
            raise _Corrupt(f"not valid JSON: {exc}") from None
        if type(obj) is not dict:
            raise _Corrupt(f"top level is a {type(obj).__name__}, not an object")
        if obj.get("format") != FORMAT:
            raise _Corrupt(f"format is {obj.get('format')!r}, expected {FORMAT!r}")
        if obj.get("version") != VERSION:
            raise _Corrupt(f"unsupported version {obj.get('version')!r} (this runtime reads "
                           f"version {VERSION})")
        digest = obj.pop("sha256", None)
        if type(digest) is not str:
            raise _Corrupt("no sha256 checksum")
        try:
            actual = hashlib.sha256(_canonical(obj)).hexdigest()
        except ValueError as exc:  # NaN/Infinity literals parsed by json.loads
            raise _Corrupt(f"non-JSON number: {exc}") from None
        if actual != digest:
            raise _Corrupt(f"checksum mismatch (file says {digest[:12]}..., content hashes to "
                           f"{actual[:12]}...)")
        state, written_at = obj.get("state"), obj.get("written_at")
        if type(state) is not dict:
            raise _Corrupt("'state' is not an object")
        if type(written_at) not in (int, float):
            raise _Corrupt("'written_at' is not a number")
        return RetainRecord(state, float(written_at), VERSION, path)

    def _move_aside(self, path: Path) -> Path | None:
        n = 1
        while True:
            aside = path.with_name(f"{path.name}.corrupt-{n}")
            if not os.path.lexists(aside):
                break
            n += 1
        try:
            os.replace(path, aside)
        except OSError as exc:
            log.error("cannot rename corrupt %s to %s: %s", path, aside, exc)
            return None
        if self.fsync:
            _fsync_dir(self.directory)
        return aside

    def _remove_temporaries(self) -> None:
        prefix = f".{self.path.name}."
        try:
            names = os.listdir(self.directory)
        except OSError:
            return
        for name in names:
            if name.startswith(prefix) and name.endswith(_TMP_SUFFIX):
                try:
                    os.unlink(self.directory / name)
                    log.info("removed leftover temporary file %s of an interrupted save",
                             self.directory / name)
                except OSError:
                    pass


def _when(t: float) -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(t))


class BackgroundWriter:
    """One thread that writes the newest submitted state through ``store.save``.

    :meth:`save` copies the state (:func:`copy_state`, so the caller may mutate its dict at
    once) and returns without touching the disk. If a state is still waiting when a newer one
    arrives, the older one is dropped (counted in :attr:`superseded`): the newest state wins, and
    there is never more than one write in progress. A dropped state that asked for an fsync
    passes that on to the one replacing it, so a durable save is never downgraded. A failed
    write is logged and counted (:attr:`errors`, :attr:`last_error`); the next submitted state
    is written as usual.

    The thread is a daemon: a process that exits without :meth:`close` loses at most the state
    that was waiting, never the integrity of the file (the store's rename protocol).
    """

    def __init__(self, store: RetainStore, *, name: str = "retain-writer") -> None:
        self.store = store
        self._cond = threading.Condition()
        self._pending: dict | None = None
        self._pending_fsync: bool | None = None
        self._submitted = 0
        self._written = 0  # sequence number of the last state taken from the slot and done
        self._closed = False
        self.writes = 0
        self.superseded = 0
        self.errors = 0
        self.last_error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def save(self, state: dict, *, fsync: bool | None = None) -> None:
        """Queue a copy of ``state`` for writing (replacing any state still waiting)."""
        self.submit(copy_state(state), fsync=fsync)

    def submit(self, snapshot: dict, *, fsync: bool | None = None) -> None:
        """Queue ``snapshot``, a result of :func:`copy_state` that nobody mutates any more
        (what :class:`runtime.housekeeping.RetainHook` passes: it saves the scan a second
        copy). ``fsync`` as in :meth:`RetainStore.save` (``None``: the store's setting)."""
        with self._cond:
            if self._closed:
                raise RuntimeError("BackgroundWriter is closed")
            want = self.store.fsync if fsync is None else bool(fsync)
            if self._pending is not None:
                self.superseded += 1
                want = want or bool(self._pending_fsync)
            self._pending, self._pending_fsync = snapshot, want
            self._submitted += 1
            self._cond.notify_all()

    def flush(self, timeout: float | None = None) -> bool:
        """Wait until every submitted state is written (or dropped); ``False`` on timeout."""
        with self._cond:
            return self._cond.wait_for(lambda: self._written == self._submitted, timeout)

    def close(self, timeout: float | None = None) -> bool:
        """Write what is waiting, stop the thread; ``False`` if it did not finish in time."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        self._thread.join(timeout)
        return not self._thread.is_alive()

    def _run(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._pending is not None or self._closed)
                if self._pending is None:
                    return
                state, sync, seq = self._pending, self._pending_fsync, self._submitted
                self._pending = self._pending_fsync = None
            try:
                self.store.save(state, checked=True, fsync=sync)
                self.writes += 1
            except Exception as exc:  # noqa: BLE001 - a writer thread must not die
                self.errors += 1
                self.last_error = exc
                log.error("retained state: background save to %s failed: %s",
                          self.store.path, exc)
            with self._cond:
                self._written = seq
                self._cond.notify_all()
