"""A true plant wrong by factors: gain, time constants and dead time scaled.

For ``G(s) = num(s)/den(s) e^{-theta s}`` with ``m`` poles at the origin (integrators):

* gain factor ``kg``: ``num -> kg num`` (the static gain, or for an integrating plant the
  velocity gain, is ``kg`` times larger);
* time factor ``kt``: every time constant (of poles and zeros) ``kt`` times longer, the gain
  kept: ``G_t(s) = kt^m G(kt s)`` (``G(kt s)`` stretches the time axis; ``kt^m`` restores the
  integrators' gain, so ``K/(s (tau s + 1))`` becomes ``K/(s (kt tau s + 1))``);
* dead-time factor ``kd``: ``theta -> kd theta``.

Coefficients are highest power first, as in :class:`sim_plant.plants.TransferFunction`.
"""

from __future__ import annotations

from sim_plant.plants import TransferFunction


def _integrators(den: tuple[float, ...]) -> int:
    m = 0
    for c in reversed(den):
        if c != 0.0:
            break
        m += 1
    return m


def _stretch(coeffs: tuple[float, ...], kt: float) -> list[float]:
    """``p(kt s)``: the coefficient of ``s^j`` times ``kt^j``."""
    n = len(coeffs) - 1
    return [c * kt ** (n - i) for i, c in enumerate(coeffs)]


def scaled_plant(tf: TransferFunction, gain: float = 1.0, tau: float = 1.0,
                 dead_time: float = 1.0) -> TransferFunction:
    """``tf`` with its gain, time constants and dead time multiplied by the factors (> 0);
    factors of exactly 1 leave the coefficients untouched (bit for bit)."""
    for name, f in (("gain", gain), ("tau", tau), ("dead_time", dead_time)):
        if not f > 0:
            raise ValueError(f"{name} factor must be > 0, got {f!r}")
    num, den = list(tf.num), list(tf.den)
    if tau != 1.0:
        m = _integrators(tf.den)
        num = [c * tau ** m for c in _stretch(tf.num, tau)]
        den = _stretch(tf.den, tau)
    if gain != 1.0:
        num = [c * gain for c in num]
    theta = tf.dead_time * dead_time if dead_time != 1.0 else tf.dead_time
    return TransferFunction(tuple(float(c) for c in num), tuple(float(c) for c in den),
                            float(theta))


__all__ = ["scaled_plant"]
