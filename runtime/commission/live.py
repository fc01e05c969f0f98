"""Bump tests on a running runtime, asked for over its control socket (``smcrt bumptest --live``).

The test is the same state machine as an offline one (:class:`runtime.commission.bumptest.
BumpTest`), added as a housekeeping hook of the running executive
(:meth:`runtime.scan.Executive.add_housekeeping`): it runs in the scan thread, changes the loop
only through commands (source ``bumptest:socket:uid=<uid>`` in the command log), and restores
the loop by itself at the end or on an abort, whether or not the client that asked for it is
still connected. The other loops, drivers and interfaces of the runtime run on undisturbed.

Requests (``{"op": "bumptest", "action": ...}`` on the control socket, see
:mod:`runtime.control`)::

    start   {"options": BumpTestOptions.to_dict()}   -> {"ok", "id"}
            {"test": "disturbance", "options": DisturbanceTestOptions.to_dict()}: the test of
            a disturbance step (runtime.commission.disturbance_test)
    status  {"id", "since": n}    -> {"ok", "id", "loop", "phase", "done", "events": [since:],
                                     "events_total", "samples", "pv", "op"}
    abort   {"id", "reason"}      -> {"ok"}: the test restores the loop and ends
    result  {"id"}                -> {"ok", "record": BumpTestRecord.to_dict() + t, u, y}
                                     (once done)

One test at a time per runtime: a second ``start`` while one runs is refused with the running
test's loop and id.
"""

from __future__ import annotations

import threading
from types import SimpleNamespace

from runtime.commission.bumptest import BumpTest, BumpTestOptions
from runtime.commission.disturbance_test import DisturbanceTest, DisturbanceTestOptions
from runtime.scan import Executive

__all__ = ["LiveBumpTests", "TESTS"]

TESTS = {"process": (BumpTestOptions, BumpTest),
         "disturbance": (DisturbanceTestOptions, DisturbanceTest)}
"""The tests a ``start`` request may ask for (``test``, default ``process``)."""


class LiveBumpTests:
    """The bump tests of one running executive (thread-safe: one control-socket thread per
    client calls :meth:`handle`)."""

    def __init__(self, executive: Executive):
        self.ex = executive
        self._lock = threading.Lock()
        self._test: BumpTest | None = None
        self._id = 0

    def handle(self, req: dict, source: str) -> dict:
        """One request (``action`` and its arguments, see the module docstring)."""
        action = req.get("action")
        if action == "start":
            return self.start(req.get("options"), source, req.get("test", "process"))
        if action not in ("status", "abort", "result"):
            return {"ok": False, "error": f"unknown bumptest action {action!r} "
                                          f"(start, status, abort, result)"}
        with self._lock:
            test, tid = self._test, self._id
        if test is None or req.get("id") != tid:
            return {"ok": False, "error": f"no bump test with id {req.get('id')!r}"
                                          + (f" (the current one is {tid})" if test else "")}
        if test.done:
            self.ex.remove_housekeeping(test.hook)
        if action == "status":
            return self._status(test, tid, req.get("since", 0))
        if action == "abort":
            reason = req.get("reason") or "aborted by the operator"
            test.abort(str(reason), interrupted=True)
            return {"ok": True}
        if not test.done:
            return {"ok": False, "error": f"bump test {tid} is still running ({test.phase})"}
        return {"ok": True, "record": {**test.rec.to_dict(), **test.rec.samples()}}

    def start(self, options, source: str, test: str = "process") -> dict:
        if test not in TESTS:
            return {"ok": False, "error": f"unknown bump test {test!r} ({', '.join(TESTS)})"}
        opts_cls, test_cls = TESTS[test]
        try:
            opts = opts_cls.from_dict(options)
        except ValueError as exc:
            return {"ok": False, "error": str(exc)}
        with self._lock:
            running = self._test
            if running is not None and not running.done:
                return {"ok": False, "error": f"a bump test of loop {running.opt.loop} is "
                                              f"running (id {self._id}, {running.phase})"}
            try:
                test = test_cls(SimpleNamespace(blocks=self.ex.blocks, executive=self.ex), opts,
                                source=f"bumptest:{source}")
            except ValueError as exc:
                return {"ok": False, "error": str(exc)}
            if running is not None:
                self.ex.remove_housekeeping(running.hook)
            self._id += 1
            self._test = test
            self.ex.bumptest = test         # its progress goes into the interfaces' snapshot
            self.ex.add_housekeeping(test.hook)
            return {"ok": True, "id": self._id}

    @staticmethod
    def _status(test: BumpTest, tid: int, since) -> dict:
        events = test.rec.events          # appended by the scan thread; a slice is a copy
        n = len(events)
        since = since if isinstance(since, int) and 0 <= since <= n else 0
        b = test.block
        return {"ok": True, "id": tid, "loop": test.opt.loop, "phase": test.phase,
                "done": test.done, "events": events[since:n], "events_total": n,
                "samples": len(test.rec.t), "pv": b.pv_raw, "op": b.op,
                "status": test.rec.status}
