"""Shared pytest configuration.

The ``vcan`` marker (design and figures: docs/vcan.md)
------------------------------------------------------
``@pytest.mark.vcan`` marks a test that needs a real SocketCAN ``vcan0``. Where it runs:

* **native**: ``vcan0`` can be bound here (a Linux kernel with SocketCAN and the interface
  up): the tests run as usual.
* **guest**: inside ``scripts/vcan-qemu`` (environment ``VCAN_QEMU_GUEST=1``): the tests run as
  usual; a guest without ``vcan0`` is a broken harness and stops the session with an error.
* **qemu**: no ``vcan0`` here, but ``scripts/vcan-qemu --check`` passes: each marked test is
  replaced on the host by a :class:`VcanGuestResult` with the same node id, which reports the
  outcome that test had in the guest (passed, failed with the guest's traceback, skipped with
  its reason). The first of them to run boots the guest once for all
  (``scripts/vcan-qemu -- python -m pytest <their node ids>``, :class:`VcanGuestSession`); the
  guest's pytest reports each test's phases on its stdout as ``VCAN-RESULT {json}`` lines
  (:func:`pytest_runtest_logreport`, when ``SMCRT_VCAN_REPORT=1``), and its whole output is a
  report section of that first item. A harness failure (no boot, watchdog) fails every item
  with the harness message.
* **unavailable**: neither: the marked tests are skipped with the reason.

``SMCRT_VCAN`` selects the policy: ``auto`` (default, as above), ``require`` (CI: no route to
a vcan0 is a failure, not a skip), ``off`` (skip them). ``SMCRT_VCAN_TIMEOUT`` is the guest
watchdog in seconds (default 300).

The ``opcua_interop`` marker (harness: tests/interop/node_client.py)
--------------------------------------------------------------------
``@pytest.mark.opcua_interop`` marks a test that talks to the OPC UA server with node-opcua
(``node`` and the node-opcua-client install of ``.ci/opcua-interop.sh``). Where either is
missing the tests are skipped with the reason; ``SMCRT_OPCUA_INTEROP`` selects the policy the
same way: ``auto`` (default), ``require`` (CI, set by ``.ci/run`` after a successful install:
missing is a failure), ``off`` (skip them).
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
VCAN_QEMU = ROOT / "scripts" / "vcan-qemu"
VCAN_CHANNEL = "vcan0"
REPORT_PREFIX = "VCAN-RESULT "


def vcan0_available(channel: str = VCAN_CHANNEL) -> bool:
    """True when a raw CAN socket can be bound to ``channel`` on this kernel."""
    if not hasattr(socket, "AF_CAN"):
        return False
    try:
        sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError:  # EAFNOSUPPORT: no SocketCAN in this kernel
        return False
    with sock:
        try:
            sock.bind((channel,))
        except OSError:  # ENODEV: no such interface
            return False
    return True


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers",
        "vcan: needs SocketCAN vcan0; runs natively when vcan0 exists, else in a QEMU guest "
        "(scripts/vcan-qemu), else skipped (docs/vcan.md)")
    policy = os.environ.get("SMCRT_OPCUA_INTEROP", "auto")
    if policy not in ("auto", "require", "off"):
        raise pytest.UsageError(f"SMCRT_OPCUA_INTEROP={policy!r}: expected auto, require or off")


def pytest_runtest_setup(item: pytest.Item) -> None:
    """``opcua_interop`` tests: skipped (or failed, under ``require``) without node-opcua."""
    if item.get_closest_marker("opcua_interop") is None:
        return
    policy = os.environ.get("SMCRT_OPCUA_INTEROP", "auto")
    if policy == "off":
        pytest.skip("SMCRT_OPCUA_INTEROP=off")
    from tests.interop.node_client import unavailable_reason
    why = unavailable_reason()
    if why is None:
        return
    if policy == "require":
        pytest.fail(f"SMCRT_OPCUA_INTEROP=require but {why}", pytrace=False)
    pytest.skip(f"no node-opcua client: {why}")


@pytest.hookimpl(trylast=True)  # after -k/-m deselection: only what will actually run
def pytest_collection_modifyitems(session: pytest.Session, config: pytest.Config,
                                  items: list[pytest.Item]) -> None:
    marked = [item for item in items if item.get_closest_marker("vcan")]
    if not marked:
        return
    if os.environ.get("VCAN_QEMU_GUEST") == "1":
        if not vcan0_available():
            pytest.exit(f"inside the vcan-qemu guest but {VCAN_CHANNEL} cannot be bound",
                        returncode=pytest.ExitCode.INTERNAL_ERROR)
        return
    policy = os.environ.get("SMCRT_VCAN", "auto")
    if policy not in ("auto", "require", "off"):
        raise pytest.UsageError(f"SMCRT_VCAN={policy!r}: expected auto, require or off")
    if policy == "off":
        _skip(marked, "SMCRT_VCAN=off")
        return
    if vcan0_available():
        return
    check = subprocess.run([sys.executable, str(VCAN_QEMU), "--check"],
                           capture_output=True, text=True)
    if check.returncode != 0 and policy == "auto":
        why = check.stderr.strip().replace("\n", "; ")
        _skip(marked, f"no SocketCAN {VCAN_CHANNEL} here and no QEMU guest: {why}")
        return
    # qemu route (or 'require' without QEMU: the items then fail with the harness's reason)
    guest = VcanGuestSession(config, [item.nodeid for item in marked])
    for i, item in enumerate(items):
        if item.get_closest_marker("vcan"):
            items[i] = VcanGuestResult.from_parent(item.parent, name=item.name, guest=guest,
                                                   original=item)


def _skip(items: list[pytest.Item], reason: str) -> None:
    for item in items:
        item.add_marker(pytest.mark.skip(reason=reason))


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    """In the guest (``SMCRT_VCAN_REPORT=1``): one ``VCAN-RESULT {json}`` line per test phase
    on the real stdout, for :class:`VcanGuestSession` on the host."""
    if os.environ.get("SMCRT_VCAN_REPORT") != "1" or os.environ.get("VCAN_QEMU_GUEST") != "1":
        return
    text = "" if report.passed else (report.longreprtext or "")
    if report.skipped and isinstance(report.longrepr, tuple):
        text = str(report.longrepr[2])          # (file, line, "Skipped: reason")
    line = json.dumps({"nodeid": report.nodeid, "when": report.when, "outcome": report.outcome,
                       "text": text[-20000:]})
    sys.__stdout__.write(f"{REPORT_PREFIX}{line}\n")  # may follow progress dots on a line
    sys.__stdout__.flush()


class VcanGuestFailure(Exception):
    """A test failed in the guest, or the guest's session (or the harness) did not run it."""


class VcanGuestSession:
    """The one guest boot that runs every collected ``vcan`` test (lazily, at the first
    :class:`VcanGuestResult` to run), and the outcome of each test in it."""

    def __init__(self, config: pytest.Config, nodeids: list[str]):
        self.config = config
        self.nodeids = nodeids
        self.results: dict[str, dict] | None = None   # nodeid -> {"outcome", "text", "when"}
        self.output = ""
        self.returncode: int | None = None

    def run(self) -> None:
        if self.results is not None:
            return
        self.results = {}
        timeout = os.environ.get("SMCRT_VCAN_TIMEOUT", "300")
        verbose = ["-" + "v" * self.config.option.verbose] if self.config.option.verbose > 0 else []
        command = [sys.executable, str(VCAN_QEMU), "--timeout", timeout, "--",
                   sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "--color=no",
                   *verbose, *self.nodeids]
        stream = self.config.getoption("capture") == "no"  # -s: show the guest run live too
        proc = subprocess.Popen(command, cwd=self.config.rootpath, text=True, errors="replace",
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                env={**os.environ, "PYTHONUNBUFFERED": "1", "SMCRT_VCAN_REPORT": "1"})
        lines = []
        for line in proc.stdout:
            before, sep, report = line.partition(REPORT_PREFIX)
            if sep:
                self._record(json.loads(report))
                line = before           # the guest's progress dots before it, if any
            lines.append(line)
            if stream:
                sys.stdout.write(line)
        self.returncode = proc.wait()
        self.output = "".join(lines)

    def _record(self, r: dict) -> None:
        """Merge one phase into the test's outcome: a failure in any phase wins, then a skip
        (at setup or in the call), then passed."""
        prev = self.results.get(r["nodeid"])
        rank = {"passed": 0, "skipped": 1, "failed": 2}
        if prev is None or rank[r["outcome"]] > rank[prev["outcome"]]:
            self.results[r["nodeid"]] = r

    def outcome(self, nodeid: str) -> dict | None:
        self.run()
        return self.results.get(nodeid)


class VcanGuestResult(pytest.Item):
    """A ``vcan`` test run in the QEMU guest, reported on the host with its node id."""

    def __init__(self, *, guest: VcanGuestSession, original: pytest.Item, **kwargs):
        super().__init__(**kwargs)
        self.guest = guest
        self.original = original
        self.own_markers = list(original.own_markers)
        self.keywords.update(original.keywords)

    def runtest(self) -> None:
        first = self.guest.results is None
        r = self.guest.outcome(self.nodeid)
        if first:
            self.add_report_section("call", "vcan guest", self.guest.output)  # shown with -rP
        if r is None:
            raise VcanGuestFailure(
                f"no result in the QEMU guest (exit status {self.guest.returncode}; 124: "
                f"watchdog, 125: harness, others: pytest)"
                + (f"\n{self.guest.output}" if first or not self.guest.results else ""))
        if r["outcome"] == "skipped":   # reported at the test's own location, as a skip marker is
            raise pytest.skip.Exception(f"in the QEMU guest: {r['text'].removeprefix('Skipped: ')}",
                                        _use_item_location=True)
        if r["outcome"] == "failed":
            first = next((ln[1:].strip() for ln in r["text"].splitlines() if ln.startswith("E ")), "")
            raise VcanGuestFailure(f"in the QEMU guest ({r['when']}): {first}\n{r['text']}")

    def repr_failure(self, excinfo, style=None):
        if isinstance(excinfo.value, VcanGuestFailure):
            return str(excinfo.value)
        return super().repr_failure(excinfo, style=style)

    def reportinfo(self):
        return self.original.reportinfo()
