"""The one interface every control law implements, and the helpers they share.

A law is constructed from a process model (:class:`runtime.models.ProcessModel`), its tuning
(keyword arguments, documented per law) and the fixed sample period ``Ts`` in seconds. Then,
once per sample::

    u = law.update(sp, pv)      # the output the law requests this sample
    ...                         # the caller applies limits, rate limits, manual mode
    law.track(u_applied)        # the output actually applied: closes the sample

``track`` is the anti-windup hook: internal models, delay lines and integrators advance with the
*applied* output, so nothing winds up while the output is held at a limit or in manual. A sample
may also be closed by ``track`` alone (manual mode: no ``update``). If ``update`` is called again
without a ``track`` in between, the previous sample is closed with the requested output, so a
law used on its own (tests, simulations without limits) needs no ``track`` calls at all, and a
caller may track only the samples whose applied output differs from the request (the loop
block does): :meth:`ControlLaw.close` closes a sample left open with its request, for a caller
that tracks a sample without ``update`` next or puts the law out of service.

``initialize(sp, pv, u)`` sets every internal state so that the next ``update(sp, pv)`` returns
``u`` (bumpless transfer from manual, or after a tuning change). Laws set their model states to
the steady state consistent with ``u`` and ``pv`` and back-calculate their integrators; when no
state of the law can absorb the difference (e.g. the boundary layer ``S/(|S|+delta)`` cannot
reach the value needed), the remainder is carried by a *transfer bias* that is added to the
output and decays to zero with time constant ``bumpless_time`` (default: the model's ``tau``),
the classic DCS "bias balance, ramp out" technique. The bias never appears when the states can
absorb the difference.

Sign convention: ``e = sp - pv``; the laws multiply by ``sign(K)`` (paper eq 5) so a
reverse-acting process (``K < 0``) is handled without the caller flipping anything.

Laws are pure: floats in, floats out; no I/O, no clock, no globals, no randomness.

A law kind declares itself on its class (the registry, :mod:`runtime.laws`, holds only where
the class is): ``kind``, ``model_kinds``, ``tuner`` and :meth:`ControlLaw.tuning_schema`. A
tuning value the constructor refuses raises :class:`TuningError` at its key (:func:`tuned`).
"""

from __future__ import annotations

import inspect
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar

from runtime.checks import (  # noqa: F401 - re-exported for the laws
    CheckError,
    check_choice,
    check_finite,
    check_nonnegative,
    check_number,
    check_positive,
)
from runtime.models import ProcessModel, check_sample_period


class TuningError(ValueError):
    """A tuning value refused, at ``path``: the keys of the offending value within the mapping
    the law (or its tuning rule) was given (``("lam",)``; ``()`` for the mapping as a whole).
    ``message`` says what is wrong without naming the key (a configuration shows it at the
    key: ``"must be a finite number > 0 (got -1)"``); ``str()`` is ``text`` when given, else
    the last key and ``message``. The same meaning as ``drivers.base.ConfigKeyError.path``."""

    def __init__(self, path: tuple = (), message: str = "", *, text: str | None = None) -> None:
        self.path = tuple(path)
        self.message = message
        super().__init__(text or (f"{self.path[-1]} {message}" if self.path else message))

    @classmethod
    def refused(cls, key: str, requirement: str, value, *, name: str | None = None
                ) -> "TuningError":
        """``key`` must be ``requirement`` and is ``value``; ``str()`` names it ``name``
        (``"lam (lambda)"``, default ``key``) in the words of :mod:`runtime.checks`."""
        return cls((key,), f"must be {requirement} (got {value!r})",
                   text=f"{name or key} must be {requirement}, got {value!r}")


def tuned(key: str, check, value, *args, name: str | None = None):
    """``check(name or key, value, *args)`` for the tuning key ``key``: a check of
    :mod:`runtime.checks` whose :class:`~runtime.checks.CheckError` becomes a
    :class:`TuningError` at ``(key,)``; ``name`` is the key as the error names it
    (``"lam (lambda)"``). Other errors (``OverflowError`` of ``float()``) pass unchanged."""
    try:
        return check(name or key, value, *args)
    except CheckError as exc:
        raise TuningError.refused(key, exc.requirement, exc.value, name=exc.name) from None


@dataclass(frozen=True)
class TuningSchema:
    """The tuning keys a law kind takes: ``keys`` in constructor order, ``required`` the keys
    without a default. Values are checked by the constructor (:class:`TuningError`)."""

    keys: tuple[str, ...]
    required: tuple[str, ...]

    @classmethod
    def of(cls, init) -> "TuningSchema":
        """The keyword-only parameters of a constructor ``init``."""
        params = [p for p in inspect.signature(init).parameters.values()
                  if p.kind is p.KEYWORD_ONLY]
        return cls(tuple(p.name for p in params),
                   tuple(p.name for p in params if p.default is p.empty))


ERROR_READINGS = ("predictor", "literal")
"""How the SMC laws read the tracking error ``e(t)`` of eqs 14 and 29 (docs/paper-notes.md, 'Error reading').

* ``"predictor"`` (default): ``e = r - (y_m^- + e_m)`` with ``e_m = y - y_m``, the
  Smith-predictor-corrected error of Figs 4 and 5. With a perfect model it equals the error of
  the delay-free model, which is what the laws were derived for; it reproduces the paper's
  figures and rejects constant loads without offset.
* ``"literal"``: ``e = r - y`` (eq 14 as printed) for IM-SMC and ``e = r - y_m^-`` (as printed
  below eq 29) for SPSMC. Kept for study: on case 4.1 IM-SMC overshoots strongly because the
  integral collects the error over the whole dead time; SPSMC leaves an offset under load.
"""


def sat(s: float, delta: float) -> float:
    """The boundary-layer switching function ``S/(|S| + delta)`` of eq (9), in (-1, 1)."""
    return s / (abs(s) + delta)


def inverse_sat(sigma: float, delta: float) -> float | None:
    """``S`` such that ``S/(|S|+delta) == sigma``; ``None`` when ``|sigma| >= 1`` (unreachable)."""
    a = abs(sigma)
    if not math.isfinite(sigma) or a >= 1.0 - 1e-12:
        return None
    return delta * sigma / (1.0 - a)


TRACKING_DEPTH = 1.0
"""How deep in the boundary layer integrator tracking may leave the sliding variable:
``|S| <= TRACKING_DEPTH * delta`` (:func:`tracking_s`). Chosen from measurements
(docs/control-laws.md, 'Anti-windup and bumpless transfer')."""


def tracking_s(sigma: float, delta: float, s_now: float, depth: float = TRACKING_DEPTH
               ) -> float:
    """The sliding variable ``S`` integrator tracking (``track``'s back-calculation) leaves a
    boundary-layer law at, for an applied output that needs ``S/(|S|+delta) == sigma`` while
    the law's own request had ``S == s_now``: the ``S`` of :func:`inverse_sat`, limited to
    ``|S| <= depth * delta`` (the bound on ``sigma``'s side when ``|sigma| >= 1`` is
    unreachable). The DCS "integrator tracking with a limited reset": held at a limit with a
    large error, ``S`` waits at the edge of the boundary layer
    (``|S/(|S|+delta)| <= depth/(1+depth)``) instead of deep in its tail, so the law recovers
    within about its closed-loop time once released. The limit applies only where it moves
    ``S`` towards ``s_now`` (the request stays on its side of the applied output: a law
    held at a limit by its own sliding term keeps asking for the limit, no sawtooth below
    it). Units: those of ``delta``."""
    bound = depth * delta
    s = inverse_sat(sigma, delta)
    if s is None:
        return bound if sigma > 0.0 else -bound
    if s > bound and s_now < s:
        return bound
    if s < -bound and s_now > s:
        return -bound
    return s


def solve_bracketed(f, lo: float, hi: float, iterations: int = 200) -> float:
    """A root of a continuous function ``f`` with a sign change on ``[lo, hi]``, by bisection.

    Deterministic and exact to the last bits; used at transfers only, never per sample. If
    ``f`` has the same sign at both ends, the end with the smaller ``|f|`` is returned.
    """
    flo, fhi = f(lo), f(hi)
    if flo == 0.0:
        return lo
    if fhi == 0.0:
        return hi
    if (flo > 0.0) == (fhi > 0.0):
        return lo if abs(flo) <= abs(fhi) else hi
    rising = fhi > 0.0
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        if mid == lo or mid == hi:
            break
        fm = f(mid)
        if fm == 0.0:
            return mid
        if (fm < 0.0) == rising:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


class ControlLaw(ABC):
    """Base class of every discrete control law (see the module docstring for the contract).

    Subclasses implement:

    * ``_compute(sp, pv) -> float``: the requested output at this sample, from the states at
      this sample; may advance per-sample integrators (the base closes the sample later);
    * ``_advance(u_applied)``: move models and delay lines one sample with the applied output
      (by default nothing: a law without an internal model). A law whose only move is its
      model's ``step`` binds it in the constructor, ``self._advance = self._model.step``: one
      Python call less per sample;
    * ``_back_calculate(u_applied)``: optional; re-balance integrators when the applied output
      differs from the requested one (called from ``track`` only when ``update`` ran);
    * ``_initialize(sp, pv, u) -> float``: set states for a bumpless start and return the output
      the next ``_compute(sp, pv)`` will give (the base covers any remainder with the transfer
      bias);
    * ``_reset()``: states to zero (the rest state of deviation variables).
    """

    # A law lives per loop and is read on every execution: its state in slots (no instance
    # dict to follow), the ones ``update`` reads first. A law kind that declares no
    # ``__slots__`` of its own keeps an instance dict for its attributes.
    __slots__ = ("_open", "_u_requested", "_bias", "model", "ts", "bumpless_time",
                 "_bias_decay")

    kind: ClassVar[str] = ""
    """Registry key, the ``kind`` of a loop's ``law`` in the config."""
    model_kinds: ClassVar[tuple[str, ...]] = ("foptd",)
    """Which reduced models (``foptd``, ``ifoptd``) this law is designed for."""
    tuner: ClassVar[str | None] = None
    """The tuning rule, ``"module:function"`` (``function(model, **options) ->
    runtime.tuning.TuningResult``, imported only when used); ``None``: no rule, the tuning is
    given as numbers."""

    @classmethod
    def tuning_schema(cls) -> TuningSchema:
        """The tuning keys this law takes: by default its constructor's keyword-only
        parameters (a law taking ``**kwargs`` overrides this)."""
        return TuningSchema.of(cls.__init__)

    def __init__(self, model: ProcessModel, ts: float, *, bumpless_time: float | None = None):
        if not isinstance(model, ProcessModel):
            raise TypeError(f"model must be a ProcessModel, got {type(model).__name__}")
        if model.kind not in self.model_kinds:
            raise ValueError(
                f"{type(self).__name__} is designed for {'/'.join(self.model_kinds).upper()} "
                f"models, got a {model.kind.upper()} model"
            )
        self.model = model
        self.ts = check_sample_period(ts)
        self.bumpless_time = (
            model.tau if bumpless_time is None
            else tuned("bumpless_time", check_positive, bumpless_time)
        )
        self._bias_decay = math.exp(-self.ts / self.bumpless_time)
        self._bias = 0.0
        self._open = False          # an update() ran and its sample is not closed yet
        self._u_requested = 0.0

    # -- public surface -------------------------------------------------------------------
    def update(self, sp: float, pv: float) -> float:
        """The output requested at this sample for set point ``sp`` and measurement ``pv``.

        Both in engineering units; the result is in OP units (deviation variables: the caller
        adds any operating-point bias). ``sp`` and ``pv`` must be finite: the loop block screens
        bad signals before they reach a law.
        """
        if self._open:          # _close_requested inline (one call less per sample); stays open
            self._advance(self._u_requested)
            if self._bias != 0.0:
                self._decay_bias()
        else:
            self._open = True
        u = self._compute(sp, pv)
        if self._bias != 0.0:
            u += self._bias
        self._u_requested = u
        return u

    def track(self, u_applied: float) -> None:
        """Close the sample with the output actually applied (after limits or manual mode)."""
        if u_applied - u_applied != 0.0:          # NaN or infinity (cheaper than isfinite)
            raise ValueError(f"track(u_applied) needs a finite output, got {u_applied!r}")
        if self._open and u_applied != self._u_requested:
            self._back_calculate(u_applied - self._bias)
        self._advance(u_applied)
        if self._bias != 0.0:
            self._decay_bias()
        self._open = False

    def initialize(self, sp: float, pv: float, u: float) -> None:
        """Set all states so that the next ``update(sp, pv)`` returns ``u`` (bumpless); a
        sample still open is closed first, with its requested output (:meth:`close`)."""
        if self._open:
            self._close_requested()
        u = float(u)
        self._bias = 0.0
        u_next = self._initialize(float(sp), float(pv), u)
        residual = u - u_next
        self._bias = residual if abs(residual) > 1e-12 * max(1.0, abs(u)) else 0.0
        self._open = False
        self._u_requested = u

    def close(self) -> None:
        """Close the sample ``update`` left open with the output it requested (nothing when no
        sample is open): what the next ``update`` would do first. For a caller that closes
        samples with ``track`` only when the applied output differs from the request (the loop
        block), before it tracks a sample without ``update`` or puts the law out of service."""
        if self._open:
            self._close_requested()

    def reset(self) -> None:
        """All states to zero: the law's rest state (deviation variables)."""
        self._bias = 0.0
        self._open = False
        self._u_requested = 0.0
        self._reset()

    @property
    def transfer_bias(self) -> float:
        """The part of the output still carried by the bumpless-transfer bias (usually 0)."""
        return self._bias

    # -- internals ------------------------------------------------------------------------
    def _close_requested(self) -> None:
        """Close a sample that ``update`` opened and no ``track`` closed: output as requested."""
        self._advance(self._u_requested)
        if self._bias != 0.0:
            self._decay_bias()
        self._open = False

    def _decay_bias(self) -> None:
        self._bias *= self._bias_decay
        if abs(self._bias) < 1e-12:
            self._bias = 0.0

    @abstractmethod
    def _compute(self, sp: float, pv: float) -> float: ...

    def _advance(self, u_applied: float) -> None:
        """Move models and delay lines one sample with the applied output (here: none)."""

    def _back_calculate(self, u_applied: float) -> None:
        """Re-balance integrators for an applied output different from the request."""

    @abstractmethod
    def _initialize(self, sp: float, pv: float, u: float) -> float: ...

    @abstractmethod
    def _reset(self) -> None: ...

    def describe(self) -> dict:
        """Parameters as plain data (for status, trends and retained state)."""
        return {"kind": self.kind, "model": self.model.to_dict(), "ts": self.ts}
