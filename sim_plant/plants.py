"""Linear plants of any order with dead time, simulated exactly (ZOH of the state-space form).

A plant ``G(s) = num(s)/den(s) * e^{-theta s}`` (integrating or not) is converted to a
controllable state-space realisation and discretised with the matrix exponential of the
augmented matrix ``[[A, B], [0, 0]]`` (exact for an input held constant between samples).
The dead time is a delay line of samples; a fractional part ``f`` of a sample is handled by
splitting the sample at ``f Ts`` and integrating each part exactly, as in
:mod:`runtime.models`. A load disturbance enters at the plant input (added to the manipulated
variable before the dead time), the usual convention of the paper's Section 4.

The paper's plants (eqs 36, 38, 40) are available by name through :data:`PAPER_PLANTS`.
numpy and scipy are used only at construction. ``step`` runs in plain Python floats for orders
up to :data:`PLAIN_MAX_ORDER` (a numpy operation on a 4x4 state costs microseconds, the whole
step in floats about one), and on numpy arrays above.

The plain-float step is generated code: at construction the update
``x+ = Phi x + Gamma v`` (and, with a fractional dead time, its two stages) is written out term
by term with the coefficients as exact float literals (``repr`` round-trips a float64) and
compiled once, as :mod:`collections` and :mod:`dataclasses` build their methods. Each component
is summed left to right, ``Phi[i][0] x[0] + ... + Phi[i][n-1] x[n-1] + Gamma[i] v``, a fixed
order that gives the same bits on every machine; numpy's matrix product sums in an order that
depends on the BLAS kernel of the CPU, so the two paths agree to rounding (about 1e-16
relative per step; ``tests/sim_plant/test_plants_plain.py`` checks 1e-12 over long runs), not
bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from runtime.models import DelayLine, split_dead_time

__all__ = ["PAPER_PLANTS", "PLAIN_MAX_ORDER", "LTIPlant", "TransferFunction", "lags"]

#: the largest state dimension stepped in plain floats (above: numpy); the generated step
#: costs about n**2 multiply-adds of interpreted Python, cheaper than numpy's per-call
#: overhead up to n of about 8
PLAIN_MAX_ORDER = 8


def _zoh(a: np.ndarray, b: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    from scipy.linalg import expm       # here, not at import: scipy costs 1-2 s of start-up

    n = a.shape[0]
    m = np.zeros((n + 1, n + 1))
    m[:n, :n] = a * h
    m[:n, n:] = b * h
    e = expm(m)
    return e[:n, :n], e[:n, n:]


@dataclass(frozen=True)
class TransferFunction:
    """``num(s)/den(s) e^{-dead_time s}``; coefficients highest power first, time in seconds."""

    num: tuple[float, ...]
    den: tuple[float, ...]
    dead_time: float = 0.0

    def dc_gain(self) -> float:
        """Static gain; ``inf`` for an integrating plant (``den`` ends in 0)."""
        if self.den[-1] == 0.0:
            return float("inf")
        return self.num[-1] / self.den[-1]


def lags(gain: float, time_constants: list[float], dead_time: float, integrator: bool = False):
    """``gain e^{-theta s} / (s^i prod(T_j s + 1))`` as a :class:`TransferFunction`."""
    den = np.array([1.0])
    for t in time_constants:
        den = np.polymul(den, [t, 1.0])
    if integrator:
        den = np.polymul(den, [1.0, 0.0])
    return TransferFunction((float(gain),), tuple(float(c) for c in den), float(dead_time))


PAPER_PLANTS = {
    # eq 36: case 4.1
    "eq36": lags(1.0, [1.0, 0.5, 0.25, 0.125], 5.0),
    # eq 38: case 4.2
    "eq38": lags(1.0, [1.0, 0.5, 0.25, 0.125], 10.0),
    # eq 40: case 4.3 (integrating)
    "eq40": lags(1.0, [1.0, 0.5, 0.2, 0.1], 20.0, integrator=True),
}


class LTIPlant:
    """Exact discrete simulation of a :class:`TransferFunction` at sample period ``ts``.

    ``step(u, load=0.0)`` applies ``u + load`` over the next sample and returns the output at
    the next sample instant; ``y`` is the current output (deviation variables, starting at rest).

    ``backend``: ``"auto"`` (default: plain floats up to :data:`PLAIN_MAX_ORDER` states, numpy
    above), ``"python"`` or ``"numpy"`` (the reference the plain-float path is tested against).
    ``x`` is the state as a numpy array (a copy).
    """

    def __init__(self, tf: TransferFunction, ts: float, backend: str = "auto"):
        if ts <= 0:
            raise ValueError(f"ts must be > 0, got {ts!r}")
        if tf.dead_time < 0:
            raise ValueError(f"dead_time must be >= 0, got {tf.dead_time!r}")
        if backend not in ("auto", "python", "numpy"):
            raise ValueError(f"backend must be 'auto', 'python' or 'numpy', got {backend!r}")
        from scipy.signal import tf2ss     # construction only (see _zoh)

        a, b, c, d = tf2ss(np.asarray(tf.num, float), np.asarray(tf.den, float))
        if np.any(np.abs(d) > 0):
            raise ValueError("plant must be strictly proper")
        self.tf = tf
        self.ts = float(ts)
        self._c = c.reshape(-1)
        nd, f = split_dead_time(tf.dead_time, ts)
        self._frac = f
        if f == 0.0:
            self._phi, self._gam = _zoh(a, b, ts)
            self._gam = self._gam.reshape(-1)
        else:
            self._phi_f, g_f = _zoh(a, b, f * ts)
            self._phi_1f, g_1f = _zoh(a, b, (1.0 - f) * ts)
            self._gam_f = g_f.reshape(-1)
            self._gam_1f = g_1f.reshape(-1)
        self._delay = DelayLine(nd + (1 if f > 0.0 else 0))
        n = a.shape[0]
        if f == 0.0:
            stages = [(self._phi, self._gam)]
        else:
            stages = [(self._phi_f, self._gam_f), (self._phi_1f, self._gam_1f)]
        finite = all(np.all(np.isfinite(m)) for st in stages for m in st) and np.all(np.isfinite(self._c))
        if backend == "python" and not finite:
            raise ValueError("backend 'python' needs a finite discretisation (ts too long for "
                             "this plant?)")
        self.backend = (("python" if n <= PLAIN_MAX_ORDER and finite else "numpy")
                        if backend == "auto" else backend)
        self.y = 0.0
        if self.backend == "python":
            self._xs: tuple[float, ...] = (0.0,) * n
            self._plain = _plain_step(stages, self._c)
        else:
            self._xn = np.zeros(n)

    @property
    def x(self) -> np.ndarray:
        """The state (controllable canonical form of :func:`scipy.signal.tf2ss`), a copy."""
        return np.array(self._xs, float) if self.backend == "python" else self._xn.copy()

    def step(self, u: float, load: float = 0.0) -> float:
        v = u + load
        if self.backend == "python":
            if self._frac == 0.0:
                self._xs, y = self._plain(self._xs, self._delay.pop_push(v))
            else:
                v_old = self._delay.pop_push(v)
                self._xs, y = self._plain(self._xs, v_old, self._delay.peek_oldest())
            self.y = y
            return y
        if self._frac == 0.0:
            vd = self._delay.pop_push(v)
            self._xn = self._phi @ self._xn + self._gam * vd
        else:
            v_old = self._delay.pop_push(v)
            v_new = self._delay.peek_oldest()
            x = self._phi_f @ self._xn + self._gam_f * v_old
            self._xn = self._phi_1f @ x + self._gam_1f * v_new
        self.y = float(self._c @ self._xn)
        return self.y


def _plain_step(stages: list[tuple[np.ndarray, np.ndarray]], c: np.ndarray):
    """Compile ``step(x, v_1[, v_2]) -> (x+, y+)``: for each stage ``s`` in turn
    ``x <- Phi_s x + Gamma_s v_s``, then ``y = c x``; plain floats, every sum left to right
    (see the module docstring). ``x`` is a tuple of ``n`` floats."""
    n = len(c)
    xs = [f"x{j}" for j in range(n)]
    args = [f"v{s}" for s in range(len(stages))]
    lines = [f"def step(x, {', '.join(args)}):", f"    {', '.join(xs)}{',' if n == 1 else ''} = x"]
    for s, (phi, gam) in enumerate(stages):
        new = [f"s{s}_{i}" for i in range(n)]
        for i in range(n):
            terms = [f"{float(phi[i, j])!r} * {xs[j]}" for j in range(n)]
            terms.append(f"{float(gam[i])!r} * v{s}")
            lines.append(f"    {new[i]} = " + " + ".join(terms))
        xs = new
    y = " + ".join(f"{float(c[j])!r} * {xs[j]}" for j in range(n)) or "0.0"
    lines.append(f"    return ({', '.join(xs)}{',' if n == 1 else ''}), {y}")
    source = "\n".join(lines) + "\n"
    namespace: dict = {}
    exec(compile(source, "<sim_plant.plants LTIPlant step>", "exec"), namespace)  # noqa: S102
    step = namespace["step"]
    step.source = source
    return step
