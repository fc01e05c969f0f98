"""Process models and their exact discrete-time (zero-order-hold) realisations.

The paper's controllers are designed on two reduced models (Camacho, Rojas, Garcia-Gabin 2007,
Section 2.1), both in deviation variables:

* FOPTD, eq (1):   ``Y(s)/U(s) = K e^{-theta s} / (tau s + 1)``
* IFOPTD, eq (2):  ``Y(s)/U(s) = K e^{-theta s} / (s (tau s + 1))``

Units: ``tau`` and ``theta`` in seconds (any consistent time unit works; the paper's "units of
time" are used unchanged), ``K`` in PV units per OP unit (for IFOPTD: PV units per OP unit per
second). A positive ``K`` is a direct-acting process (PV rises when OP rises).

Discretisation is exact for a piecewise-constant input (zero-order hold), never Euler:

* a first-order lag ``tau dx/dt = -x + K u`` becomes ``x+ = a x + K (1 - a) u`` with
  ``a = exp(-Ts/tau)``;
* the integrating lag ``dv/dt = (K u - v)/tau, dy/dt = v`` becomes
  ``v+ = a v + K (1-a) u`` and ``y+ = y + tau (1-a) v + K (Ts - tau (1-a)) u``.

Dead time is a delay line of samples. When ``theta/Ts`` is not an integer, ``theta = (d + f) Ts``
with integer ``d`` and ``0 < f < 1``: over one sample the delayed input holds the older value
``u[k-d-1]`` for the first ``f Ts`` and ``u[k-d]`` for the remaining ``(1-f) Ts``. The update is
split at that instant and each part is integrated exactly (the modified z-transform), so the
delayed model is exact for any ``theta``, not rounded to a whole number of samples. The
integrating model reads its delayed output instead from the delay-free trajectory ``theta``
earlier (one hold of ``(1 - f) Ts`` per sample, kept in a ring of ``d + 1`` values): the same
exact ZOH in another floating-point order (:class:`IntegratingLagZOH`).

Derivatives of model outputs are read from the model states (``dy/dt = (K u - x)/tau`` for the
lag, ``dy/dt = v`` for the integrating lag), never by differencing.

Everything here is pure arithmetic on Python floats: no I/O, no clock, no globals.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import accumulate, repeat
from operator import add, mul
from typing import Literal

from runtime.checks import check_nonnegative, check_nonzero, check_positive

MAX_DEAD_TIME_SAMPLES = 1_000_000
"""The most sample periods a dead time may span: a loop's model dead time at the loop's
period, a simulated linear plant's at the sim device's ``dt``. The laws and the simulation
hold a dead time as a buffer of one float per sample (:class:`DelayLine`,
:mod:`sim_plant.plants`), so a tiny period or a huge dead time would allocate without bound
(8 MB per buffer at this limit). Checked by the configuration validator and the plant
grammar (:mod:`sim_plant.catalog`)."""


def check_sample_period(ts: float) -> float:
    """Validate a sample period ``Ts`` in seconds (finite, > 0) and return it as a float."""
    return check_positive("Ts", ts)


@dataclass(frozen=True)
class ProcessModel:
    """A reduced process model: FOPTD (eq 1) or IFOPTD (eq 2).

    Attributes:
        kind: ``"foptd"`` (self-regulating) or ``"ifoptd"`` (integrating).
        gain: ``K``; PV units per OP unit (FOPTD) or per OP unit per second (IFOPTD). Non-zero;
            its sign is the process action (negative: reverse acting).
        tau: time constant ``tau`` in seconds, > 0.
        dead_time: dead time ``theta`` in seconds, >= 0.
    """

    kind: Literal["foptd", "ifoptd"]
    gain: float
    tau: float
    dead_time: float

    def __post_init__(self) -> None:
        if self.kind not in ("foptd", "ifoptd"):
            raise ValueError(f"model kind must be 'foptd' or 'ifoptd', got {self.kind!r}")
        object.__setattr__(self, "gain", check_nonzero("gain (K)", self.gain))
        object.__setattr__(self, "tau", check_positive("tau", self.tau))
        object.__setattr__(self, "dead_time", check_nonnegative("dead_time (theta)", self.dead_time))

    @property
    def integrating(self) -> bool:
        return self.kind == "ifoptd"

    @property
    def sign(self) -> float:
        """``sign(K)``: +1.0 for direct-acting, -1.0 for reverse-acting processes."""
        return 1.0 if self.gain > 0 else -1.0

    def to_dict(self) -> dict:
        return {"kind": self.kind, "gain": self.gain, "tau": self.tau, "dead_time": self.dead_time}


def FOPTD(gain: float, tau: float, dead_time: float) -> ProcessModel:
    """``K e^{-theta s}/(tau s + 1)``, eq (1)."""
    return ProcessModel("foptd", gain, tau, dead_time)


def IFOPTD(gain: float, tau: float, dead_time: float) -> ProcessModel:
    """``K e^{-theta s}/(s (tau s + 1))``, eq (2)."""
    return ProcessModel("ifoptd", gain, tau, dead_time)


class DelayLine:
    """A fixed delay of ``n`` samples: ``pop_push(u)`` returns the value pushed ``n`` calls ago.

    ``n == 0`` passes values straight through. A ring buffer of plain floats: no allocation per
    sample.
    """

    __slots__ = ("_buf", "_i", "n")

    def __init__(self, n: int, fill: float = 0.0) -> None:
        if n < 0:
            raise ValueError(f"delay length must be >= 0 samples, got {n}")
        self.n = int(n)
        self._buf = [float(fill)] * max(self.n, 1)
        self._i = 0

    def fill(self, value: float) -> None:
        """Set every stored sample to ``value`` (the steady state of a constant input)."""
        v = float(value)
        for i in range(len(self._buf)):
            self._buf[i] = v

    def pop_push(self, u: float) -> float:
        if self.n == 0:
            return u
        i = self._i
        old = self._buf[i]
        self._buf[i] = u
        self._i = i + 1 if i + 1 < self.n else 0
        return old

    def peek_oldest(self) -> float:
        """The value that the next ``pop_push`` will return (``u`` itself when ``n == 0``)."""
        return self._buf[self._i]

    def snapshot(self) -> list[float]:
        """Stored samples, oldest first."""
        if self.n == 0:
            return []
        return self._buf[self._i:] + self._buf[: self._i]


def split_dead_time(dead_time: float, ts: float) -> tuple[int, float]:
    """Split ``theta = (d + f) Ts`` into whole samples ``d`` and a fraction ``0 <= f < 1``.

    A fraction within 1e-9 of a whole sample is rounded to it, so that ``theta = 5.0`` at
    ``Ts = 0.1`` is exactly 50 samples despite binary floating point.
    """
    x = dead_time / ts
    d = math.floor(x + 1e-9)
    f = x - d
    if f < 1e-9:
        f = 0.0
    return int(d), float(f)


class _DelayedZOH:
    """Shared part of the ZOH models: the input dead time as an inline ring buffer.

    The ring is kept in the model itself (not a :class:`DelayLine` object) because a method
    call per sample would double the cost of the laws' hot path (for the same reason one
    object steps both the delayed and the delay-free copy, ``y`` and ``y_free``).
    With a fraction of a sample the ring holds ``d + 1`` samples, so both ``u[k-d]`` and
    ``u[k-d-1]`` are at hand. :class:`IntegratingLagZOH` keeps delayed outputs in the ring
    instead (``d + 1`` values).
    """

    __slots__ = ("gain", "tau", "ts", "y", "_frac", "_buf", "_i", "_n")

    def _init_delay(self, dead_time: float, ts: float) -> None:
        d, f = split_dead_time(dead_time, ts)
        self._frac = f
        self._n = d + (1 if f > 0.0 else 0)
        self._buf = [0.0] * max(self._n, 1)
        self._i = 0

    def _fill(self, u: float) -> None:
        u = float(u)
        for i in range(len(self._buf)):
            self._buf[i] = u

    @property
    def delay_samples(self) -> tuple[int, float]:
        """The dead time as ``(whole samples d, fraction f)``."""
        return (self._n - (1 if self._frac > 0.0 else 0), self._frac)


class LagZOH(_DelayedZOH):
    """Exact ZOH realisation of ``K/(tau s + 1)`` with an optional input dead time.

    ``step(u)`` applies input ``u`` (held over the next sample, after the dead time) and returns
    the output at the next sample instant; ``y`` is the current output. ``y_free`` is the
    output of the same lag without the dead time, stepped with the same input (the delay-free
    model ``G_m^-`` of a Smith predictor; equal to ``y`` when there is no dead time): a law
    reads both model outputs from one object and advances them with one call.
    """

    __slots__ = ("y_free", "_a", "_b", "_a_f", "_b_f", "_a_1f", "_b_1f")

    def __init__(self, gain: float, tau: float, ts: float, dead_time: float = 0.0) -> None:
        self.gain = float(gain)
        self.tau = float(tau)
        self.ts = float(ts)
        self.y = self.y_free = 0.0
        self._init_delay(dead_time, ts)
        self._a = math.exp(-ts / tau)
        self._b = self.gain * (1.0 - self._a)
        f = self._frac
        self._a_f = math.exp(-f * ts / tau)
        self._b_f = self.gain * (1.0 - self._a_f)
        self._a_1f = math.exp(-(1.0 - f) * ts / tau)
        self._b_1f = self.gain * (1.0 - self._a_1f)

    def set_steady(self, u: float) -> None:
        """Set the state to the steady state of a constant input ``u`` (delay line filled)."""
        self.y = self.y_free = self.gain * u
        self._fill(u)

    def set_state(self, y: float, u_history: float, *, y_free: float | None = None) -> None:
        """Set the output to ``y``, the delay-free output to ``y_free`` (default ``y``) and the
        delay line to the constant input ``u_history``."""
        self.y = float(y)
        self.y_free = self.y if y_free is None else float(y_free)
        self._fill(u_history)

    def step(self, u: float) -> float:
        a, b = self._a, self._b
        self.y_free = a * self.y_free + b * u
        n = self._n
        if n == 0:
            y = a * self.y + b * u
        else:
            buf = self._buf
            i = self._i
            u_old = buf[i]               # u[k-d] (integer delay) or u[k-d-1] (fractional)
            buf[i] = u
            i += 1
            if i == n:
                i = 0
            self._i = i
            if self._frac == 0.0:
                y = a * self.y + b * u_old
            else:
                # u[k-d-1] acts over the first f*Ts of the sample, u[k-d] over the rest.
                x = self._a_f * self.y + self._b_f * u_old
                y = self._a_1f * x + self._b_1f * buf[i]
        self.y = y
        return y

    def dydt(self, u: float) -> float:
        """Exact ``dy/dt = (K u - y)/tau`` at the current instant for the input ``u`` acting now.

        Only meaningful for the delay-free lag, where the acting input is the one applied.
        """
        return (self.gain * u - self.y) / self.tau


class IntegratingLagZOH(_DelayedZOH):
    """Exact ZOH realisation of ``K/(s (tau s + 1))`` with an optional input dead time.

    The model's states: ``v`` (= dy/dt, PV units per second) and ``y`` (PV units).
    ``step(u)`` returns the output at the next sample. Over a hold of length ``h``:
    ``v+ = a v + K(1-a) u``, ``y+ = y + tau(1-a) v + K(h - tau(1-a)) u`` with
    ``a = exp(-h/tau)``. ``y_free`` and ``v_free`` are the states of the model without the
    dead time, stepped with the same input (as in :class:`LagZOH`); ``y`` is the delayed
    output.

    The delayed output ``y`` is not integrated a second time: with ``theta = (d + f) Ts`` it
    is the delay-free trajectory ``theta`` earlier, ``y[k+1] = y_free((k + 1 - d - f) Ts)``,
    i.e. one hold of ``(1 - f) Ts`` from the delay-free state at sample ``k - d`` with the
    input ``u[k-d]`` (the whole sample when ``f = 0``). Each ``step`` computes that value from
    the delay-free state and input of its own sample and keeps it ``d`` samples in the ring:
    one sub-step per sample instead of two (issue 17). Only ``y`` of the delayed copy is kept
    (its rate is no state here: the laws read ``v_free``). :meth:`set_state` gives the same
    trajectories as two independent copies would: the ring holds the delayed copy's own
    trajectory under the constant history input, and where the given delayed and delay-free
    states are not one trajectory ``theta`` apart, their difference (a free response:
    ``dy + tau dv (1 - exp(-t/tau))``) is added from then on. ``set_state`` is O(d): it
    fills the ring.
    """

    __slots__ = ("y_free", "v_free", "_c", "_diff")

    def __init__(self, gain: float, tau: float, ts: float, dead_time: float = 0.0) -> None:
        self.gain = float(gain)
        self.tau = float(tau)
        self.ts = float(ts)
        self.y = self.y_free = 0.0
        self.v_free = 0.0
        self._init_delay(dead_time, ts)
        d = self._n - (1 if self._frac > 0.0 else 0)
        self._n = d + 1                  # the ring: this sample's value and the d before it
        self._buf = [0.0] * (d + 1)
        # one sample's coefficients, then the y part of a (1 - f) Ts hold's: one tuple read
        self._c = self._coefficients(ts) + self._coefficients((1.0 - self._frac) * ts)[2:]
        self._diff = None                # or [samples to wait, offset, decaying part]

    def _coefficients(self, h: float) -> tuple[float, float, float, float]:
        a = math.exp(-h / self.tau)
        k = self.gain
        return a, k * (1.0 - a), self.tau * (1.0 - a), k * (h - self.tau * (1.0 - a))

    @property
    def delay_samples(self) -> tuple[int, float]:
        return (self._n - 1, self._frac)

    def _free_response(self, y: float, v: float, u: float, t: float) -> tuple[float, float]:
        """``(y, v)`` after ``t`` seconds from ``(y, v)`` under the constant input ``u``."""
        e = math.exp(-t / self.tau)
        w = v - self.gain * u
        return (y + self.tau * (1.0 - e) * w + self.gain * u * t, self.gain * u + w * e)

    def set_state(self, y: float, v: float, u_history: float, *,
                  y_free: float | None = None) -> None:
        """Set ``y``, ``v``, the delay-free states to ``y_free`` (default ``y``) and ``v``, and
        the input over the last dead time to the constant ``u_history``."""
        y, v, u = float(y), float(v), float(u_history)
        self.y = y
        self.v_free = v
        self.y_free = y if y_free is None else float(y_free)
        d, f, ts = self._n - 1, self._frac, self.ts
        # The ring: the delayed copy's outputs at the next d samples (index 1 on; index 0 is
        # written by the next step before it is read), _free_response's y at j Ts.
        ku, tw = self.gain * u, self.tau * (v - self.gain * u)
        if tw == 0.0 and ku == 0.0:      # at rest
            self._buf = [y] * (d + 1)
        elif tw == 0.0:                  # at the history input's rate: a ramp, summed
            self._buf = list(accumulate(repeat(ku * ts, d), add, initial=y))
        else:                            # the powers of a = exp(-Ts/tau) as products
            powers = accumulate(repeat(self._c[0], d), mul)
            self._buf = [y] + [y + tw * (1.0 - e) + ku * (j * ts)
                               for j, e in enumerate(powers, 1)]
        self._i = 0
        # The delayed copy's state one dead time on, against the delay-free state now.
        y_th, v_th = self._free_response(y, v, u, (d + f) * ts)
        dy, dv = y_th - self.y_free, v_th - v
        if dy == 0.0 and dv == 0.0:
            self._diff = None
        else:
            self._diff = [d, dy + self.tau * dv,
                          -self.tau * dv * math.exp(-(1.0 - f) * ts / self.tau)]

    def step(self, u: float) -> float:
        a, bv, cy, dy, cz, dz = self._c
        y, v = self.y_free, self.v_free
        self.y_free = y + cy * v + dy * u
        self.v_free = a * v + bv * u
        y_next = y + cz * v + dz * u     # y_free (1 - f) Ts after this sample's start
        buf = self._buf
        i = self._i
        buf[i] = y_next
        i += 1
        if i == self._n:
            i = 0
        self._i = i
        y_del = buf[i]                   # computed d samples ago (this one when d = 0)
        if self._diff:
            y_del = self._difference(y_del)
        self.y = y_del
        return y_del

    def _difference(self, y_del: float) -> float:
        """Add the free response of the difference left by :meth:`set_state` (class doc)."""
        diff = self._diff
        wait, off, g = diff
        if wait > 0:
            diff[0] = wait - 1           # a ring value from set_state: exact already
            return y_del
        diff[2] = self._c[0] * g
        return y_del + off + g


def make_lag(model: ProcessModel, ts: float, with_dead_time: bool):
    """The model's exact ZOH realisation, with or without its dead time."""
    theta = model.dead_time if with_dead_time else 0.0
    if model.integrating:
        return IntegratingLagZOH(model.gain, model.tau, ts, theta)
    return LagZOH(model.gain, model.tau, ts, theta)
