"""A runtime built from a configuration file in lockstep (virtual clock, the built-in simulated
plant) for online-change tests that must be deterministic: the real :class:`Reloader` path
(load, validate, diff, prepare, one command taken by a scan), its call in a thread while this
thread runs the scans, and each scan's outputs recorded by a housekeeping hook."""

from __future__ import annotations

import threading
from pathlib import Path

from runtime.clock import VirtualClock
from runtime.config.build import build
from runtime.config.validate import load_config
from runtime.online_change import Reloader


class Lockstep:
    """``rt`` built from ``path`` (cold start, no retained state, trend or journal), opened;
    ``rows``: per scan ``(t, {loop: op}, {point: value written}, {loop: working SP})``."""

    def __init__(self, path: Path):
        self.rt = build(load_config(path), clock=VirtualClock(), use_retain=False,
                        use_config_trend=False, use_journal=False, cold_start=True)
        self.ex = self.rt.executive
        self.reloader = Reloader(self.rt)
        self.rows: list[tuple[float, dict, dict]] = []
        self.ex.add_housekeeping(lambda ex, t: self.rows.append(
            (t, {n: b.op for n, b in self.rt.blocks.items()}, dict(ex.outputs),
             {n: b.sp for n, b in self.rt.blocks.items()})))
        self.rt.open()

    def run(self, seconds: float) -> None:
        self.ex.run(duration=seconds, open_drivers=False, report=False)

    def _scan_while(self, call) -> dict:
        ans: dict = {}
        th = threading.Thread(target=lambda: ans.update(call()))
        th.start()
        while th.is_alive():            # a scan only when the command waits: deterministic
            if self.ex._commands:
                self.ex.run(scans=1, open_drivers=False, report=False)
            else:
                th.join(0.001)
        th.join()
        return ans

    def reload(self, path: Path, **kw) -> dict:
        """``Reloader.reload(path)`` while the scans run (the scan that applies it is one of
        them); the answer, with ``scan_time``."""
        return self._scan_while(lambda: self.reloader.reload(path, source="test", **kw))

    def apply(self, proposal: Path, **kw) -> dict:
        return self._scan_while(lambda: self.reloader.apply(proposal, source="test", **kw))

    def ops(self, loop: str) -> tuple[list[float], list[float]]:
        return [r[0] for r in self.rows], [r[1][loop] for r in self.rows]

    def sps(self, loop: str) -> list[float]:
        return [r[3][loop] for r in self.rows]

    def close(self) -> None:
        for d in self.rt.drivers.values():
            d.close()


def largest_move(t: list[float], y: list[float], t0: float, t1: float) -> float:
    """The largest per-scan move of ``y`` over the scans at ``t0 <= t < t1``."""
    return max(abs(y[i] - y[i - 1]) for i in range(1, len(t)) if t0 <= t[i] < t1)
