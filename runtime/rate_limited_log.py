"""Warnings that a flood of bad clients cannot turn into a flood of log lines."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

__all__ = ["RateLimitedLog"]


class RateLimitedLog:
    """Warnings of one kind at most every ``interval`` s, each followed by the number of the
    same kind left out since the previous one (a flood of bad clients does not flood the log).
    ``now`` is a monotonic clock in s."""

    def __init__(self, logger: logging.Logger, interval: float = 10.0,
                 now: Callable[[], float] = time.monotonic):
        self.logger, self.interval, self.now = logger, interval, now
        self._last: dict[str, float] = {}
        self._left_out: dict[str, int] = {}

    def warning(self, kind: str, msg: str, *args, exc_info: bool = False) -> None:
        t = self.now()
        last = self._last.get(kind)
        if last is not None and t - last < self.interval:
            self._left_out[kind] = self._left_out.get(kind, 0) + 1
            return
        n = self._left_out.pop(kind, 0)
        self._last[kind] = t
        self.logger.warning(msg + (f" ({n} more of these in the last {t - last:.0f} s)"
                                   if n else ""), *args, exc_info=exc_info)
