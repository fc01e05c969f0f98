"""The integrating model's delayed output read from a ring of delay-free values (issue 17)
agrees with the two independent copies it replaced: the delayed copy integrated on its own
with the delayed input, in two sub-steps when the dead time has a fraction of a sample.

The reference below is that former formula, kept here only as the yardstick: the same exact
ZOH in another floating-point order, so the two agree to rounding (1e-12 relative), not to
the bit.
"""

from __future__ import annotations

import math
import random

import pytest

from runtime.models import IntegratingLagZOH, split_dead_time


class TwoCopies:
    """The delayed copy integrated with its own delayed input (the pre-issue-17 step)."""

    def __init__(self, gain, tau, ts, dead_time):
        self.k, self.tau, self.ts = gain, tau, ts
        d, self.f = split_dead_time(dead_time, ts)
        self.n = d + (1 if self.f > 0.0 else 0)
        self.buf = [0.0] * max(self.n, 1)
        self.i = 0
        self.y = self.v = self.y_free = self.v_free = 0.0

    def coef(self, h):
        a = math.exp(-h / self.tau)
        return a, self.k * (1.0 - a), self.tau * (1.0 - a), self.k * (h - self.tau * (1.0 - a))

    def set_state(self, y, v, u_history, y_free):
        self.y, self.v, self.v_free, self.y_free = y, v, v, y_free
        self.buf = [u_history] * len(self.buf)

    def sub(self, y, v, u, h):
        a, bv, cy, dy = self.coef(h)
        return y + cy * v + dy * u, a * v + bv * u

    def step(self, u):
        self.y_free, self.v_free = self.sub(self.y_free, self.v_free, u, self.ts)
        if self.n == 0:
            self.y, self.v = self.sub(self.y, self.v, u, self.ts)
            return self.y
        u_old = self.buf[self.i]
        self.buf[self.i] = u
        self.i = (self.i + 1) % self.n
        if self.f == 0.0:
            self.y, self.v = self.sub(self.y, self.v, u_old, self.ts)
        else:
            y, v = self.sub(self.y, self.v, u_old, self.f * self.ts)
            self.y, self.v = self.sub(y, v, self.buf[self.i], (1.0 - self.f) * self.ts)
        return self.y


def _inputs(rng, n):
    u, out = 0.0, []
    for _ in range(n):
        if rng.random() < 0.05:
            u = rng.uniform(-2.0, 2.0)           # steps, as a law's output makes them
        out.append(u + 0.1 * math.sin(len(out) * 0.3))
    return out


def _close(new, old, scale):
    return abs(new - old) <= 1e-12 * scale


@pytest.mark.parametrize("seed", range(40))
def test_ring_matches_two_copies_for_random_states_dead_times_and_fractions(seed):
    rng = random.Random(seed)
    ts = rng.choice([0.05, 0.1, 0.2, 1.0])
    samples = rng.choice([0, 1, 2, 7, 31])
    frac = rng.choice([0.0, 0.0, rng.random(), 0.5, 1e-6 + rng.random() * 1e-3, 0.999])
    theta = (samples + frac) * ts
    gain = rng.choice([-1.0, 1.0]) * rng.uniform(0.05, 5.0)
    tau = rng.uniform(0.2, 20.0) * ts
    new, old = IntegratingLagZOH(gain, tau, ts, theta), TwoCopies(gain, tau, ts, theta)
    assert new.delay_samples == split_dead_time(theta, ts)
    if seed % 4:                                 # seed 0, 4, ...: from rest
        y, v, uh = rng.uniform(-5, 5), rng.uniform(-1, 1), rng.uniform(-2, 2)
        y_free = rng.choice([y, rng.uniform(-5, 5)])     # consistent or not: both mean it
        new.set_state(y, v, uh, y_free=y_free)
        old.set_state(y, v, uh, y_free)
    for k, u in enumerate(_inputs(rng, 400)):
        yn, yo = new.step(u), old.step(u)
        scale = max(1.0, abs(yo), abs(old.y_free))
        assert _close(yn, yo, scale), (k, yn, yo)
        assert new.y == yn
        assert new.y_free.hex() == old.y_free.hex() and new.v_free.hex() == old.v_free.hex()


def test_a_restart_mid_run_refills_the_ring():
    """``set_state`` after a run: the old ring contents are gone, the new state alone counts."""
    new, old = IntegratingLagZOH(0.7, 1.28, 0.1, 2.064), TwoCopies(0.7, 1.28, 0.1, 2.064)
    rng = random.Random(7)
    for u in _inputs(rng, 100):
        new.step(u), old.step(u)
    new.set_state(1.5, -0.2, 0.3, y_free=4.0)
    old.set_state(1.5, -0.2, 0.3, 4.0)
    assert new.y == 1.5
    for u in _inputs(rng, 300):
        yn, yo = new.step(u), old.step(u)
        assert _close(yn, yo, max(1.0, abs(yo)))


@pytest.mark.parametrize("u_history", [0.0, 0.45])
def test_a_state_at_the_history_input_rate_fills_the_ring_as_the_two_copies(u_history):
    """``v = K u_history`` (the laws' initial states: SPSMC at rest, MM99's ramp) takes the
    ring's shortcut; the outputs still follow the two copies."""
    gain, tau, ts, theta = -0.8, 1.28, 0.1, 2.064
    new, old = IntegratingLagZOH(gain, tau, ts, theta), TwoCopies(gain, tau, ts, theta)
    v = gain * u_history
    new.set_state(3.0, v, u_history, y_free=3.0 + v * theta)
    old.set_state(3.0, v, u_history, 3.0 + v * theta)
    for u in _inputs(random.Random(3), 300):
        yn, yo = new.step(u), old.step(u)
        assert _close(yn, yo, max(1.0, abs(yo)))
