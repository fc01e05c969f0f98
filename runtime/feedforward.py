"""Feedforward from a measured disturbance: a static gain, a lead-lag and a dead time.

    term(s) = gain * (lead s + 1) / (lag s + 1) * exp(-dead_time s) * d(s)

``d``: the disturbance input (its point's units), ``term``: OP units, added to the law's
output (``gain`` in OP units per disturbance unit: its sign is the engineer's, e.g.
``-Kd/Kp`` for a disturbance of gain ``Kd`` on a process of gain ``Kp``). ``lead``, ``lag``,
``dead_time`` in s. :class:`LeadLag` is pure (no clock, no I/O): time enters as the sample
period ``ts``.

Discretisation (sample period ``ts``, the loop's): the lag is the exact zero-order-hold
first-order lag, ``x[k+1] = a x[k] + (1 - a) d[k]`` with ``a = exp(-ts / lag)``, and the
lead-lag is its partial fraction ``lead/lag * d[k] + (1 - lead/lag) * x[k]``; ``lag = 0`` is
a static gain (``lead`` must then be 0: a pure lead is not realisable). The dead time is a
delay of ``round(dead_time / ts)`` samples (the disturbance as sampled that many executions
ago): a fraction of a sample is rounded, which for a feedforward costs less than the
measurement's own noise.

How the block uses it (:class:`runtime.block.LoopBlock`): the term is added to the law's
request in AUTO/CASCADE, before the rate limit and the output limits; the law is told the
applied output *minus* the term (``track``), so its integrators and internal models see only
their own share and never fight the feedforward, and a saturated total does not wind the law
up. In every other mode the term keeps being computed, so AUTO starts bumplessly. A
disturbance input that is not GOOD holds the last term and raises the alarm ``ff_bad``; when
it is good again the filter restarts at the new value and the law takes up the difference
(bumpless: the output does not jump).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

__all__ = ["FeedforwardConfig", "LeadLag", "ideal_feedforward"]


@dataclass(frozen=True)
class FeedforwardConfig:
    """``input``: the disturbance input signal; ``gain`` (OP units per input unit), ``lead``,
    ``lag``, ``dead_time`` (s) of :class:`LeadLag`."""

    input: str
    gain: float
    lead: float = 0.0
    lag: float = 0.0
    dead_time: float = 0.0

    def __post_init__(self) -> None:
        if not math.isfinite(self.gain):
            raise ValueError(f"feedforward gain must be finite, got {self.gain!r}")
        for key in ("lead", "lag", "dead_time"):
            v = getattr(self, key)
            if not (v >= 0 and math.isfinite(v)):
                raise ValueError(f"feedforward {key} must be >= 0 s, got {v!r}")
        if self.lead > 0 and self.lag == 0:
            raise ValueError("feedforward lead needs a lag > 0 (a pure lead is not realisable)")


def ideal_feedforward(process, disturbance, input: str = "d") -> tuple[FeedforwardConfig, list[str]]:
    """The feedforward that cancels a measured disturbance, from two FOPTD models: the
    process ``Gp = Kp e^(-Lp s)/(Tp s + 1)`` (PV per OP unit) and the disturbance's path
    ``Gd = Kd e^(-Ld s)/(Td s + 1)`` (PV per disturbance unit), both identified by a step
    (``smcrt identify`` with the disturbance as the step's input). Then ``Gff = -Gd/Gp``:
    ``gain = -Kd/Kp``, ``lead = Tp``, ``lag = Td``, ``dead_time = Ld - Lp``. A disturbance
    that reaches the PV sooner than the output does (``Ld < Lp``) cannot be cancelled: the
    dead time is then 0 and the note says so (the usual static or lead-lag compromise).
    Returns the configuration and the notes."""
    for m, what in ((process, "process"), (disturbance, "disturbance")):
        if getattr(m, "kind", "foptd") != "foptd":
            raise ValueError(f"the {what} model must be FOPTD (an integrating path needs "
                             "another design)")
    notes = []
    delay = disturbance.dead_time - process.dead_time
    if delay < 0:
        notes.append(f"the disturbance reaches the PV {-delay:g} s before the output does: "
                     "not realisable exactly; dead_time 0 (the feedforward acts at once)")
        delay = 0.0
    cfg = FeedforwardConfig(input, -disturbance.gain / process.gain, lead=process.tau,
                            lag=disturbance.tau, dead_time=delay)
    return cfg, notes


class LeadLag:
    """``gain (lead s + 1)/(lag s + 1) e^(-dead_time s)`` sampled every ``ts`` s (see the
    module docstring); :meth:`reset` to a steady state, :meth:`update` once per sample."""

    __slots__ = ("gain", "ts", "delay", "_a", "_direct", "_x", "_buf")

    def __init__(self, cfg: FeedforwardConfig, ts: float):
        if not (ts > 0 and math.isfinite(ts)):
            raise ValueError(f"sample period must be > 0 s, got {ts!r}")
        self.gain = cfg.gain
        self.ts = ts
        self.delay = int(round(cfg.dead_time / ts))
        self._a = math.exp(-ts / cfg.lag) if cfg.lag > 0 else 0.0
        self._direct = cfg.lead / cfg.lag if cfg.lag > 0 else 1.0   # share of d passed at once
        self._x = 0.0
        self._buf: deque[float] = deque(maxlen=self.delay + 1)

    def reset(self, d: float) -> float:
        """Steady state at input ``d`` (as if it had always been ``d``); the term."""
        self._x = d
        self._buf.clear()
        self._buf.extend([d] * (self.delay + 1))
        return self.gain * d

    def update(self, d: float) -> float:
        """One sample of input ``d`` (finite); the term (OP units)."""
        buf = self._buf
        buf.append(d)
        dd = buf[0]                      # d, delay samples ago
        x = self._x
        term = self.gain * (self._direct * dd + (1.0 - self._direct) * x)
        self._x = self._a * x + (1.0 - self._a) * dd
        return term
