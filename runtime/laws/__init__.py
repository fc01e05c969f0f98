"""Discrete control laws, chosen by name like python-can chooses an interface.

One entry per kind: ``LAWS`` maps a config ``kind`` to ``"module:Class"``, imported only when
that kind is looked up. Everything else about the kind is declared on its class
(:class:`~runtime.laws.base.ControlLaw`): ``kind`` (the same key), ``model_kinds`` (the reduced
models it accepts), ``tuner`` (its tuning rule, ``"module:function"``, or ``None``) and
``tuning_schema()`` (its tuning keys, which are required); its constructor refuses a value with
:class:`~runtime.laws.base.TuningError` at the key. Third-party laws register through the
entry-point group ``smc_runtime.laws`` (``name = "package.module:Class"``).

>>> from runtime.models import FOPTD
>>> from runtime.laws import create_law
>>> law = create_law("pid", FOPTD(1.0, 1.3, 5.68), ts=0.1, kc=0.2, ti=1.3)
"""

from __future__ import annotations

from drivers.lazy_registry import LazyRegistry, load_target
from runtime.laws.base import ControlLaw, TuningError, TuningSchema
from runtime.models import ProcessModel

LAWS: dict[str, str] = {
    # the paper's laws
    "imsmc": "runtime.laws.imsmc:IMSMC",
    "tdsmc": "runtime.laws.tdsmc:TDSMC",
    "spsmc": "runtime.laws.spsmc:SPSMC",
    # the baselines of Section 4, and a plain PID
    "smc": "runtime.laws.smc_classic:ClassicSMC",
    "imc": "runtime.laws.imc:IMC",
    "smith_pid": "runtime.laws.smith_pid:SmithPID",
    "mm99": "runtime.laws.mm99:MM99",
    "pid": "runtime.laws.pid:PID",
}

ENTRY_POINT_GROUP = "smc_runtime.laws"

_REGISTRY = LazyRegistry("law kind", LAWS, ENTRY_POINT_GROUP)


def known_kinds() -> list[str]:
    """Every law kind: the built-in ones in registry order, then the plug-ins, sorted."""
    return _REGISTRY.known()


def law_class(kind: str) -> type[ControlLaw]:
    """The class registered for ``kind``; ``ValueError`` listing the known kinds otherwise, or
    when the class is not a :class:`ControlLaw` declaring that ``kind``."""
    target = _REGISTRY.target(kind)
    cls = load_target(target)
    if not (isinstance(cls, type) and issubclass(cls, ControlLaw)) or cls.kind != kind:
        raise ValueError(f"law kind {kind!r} is registered as {target}, which is not a "
                         f"ControlLaw with kind = {kind!r}")
    return cls


def create_law(kind: str, model: ProcessModel, ts: float, **tuning) -> ControlLaw:
    """Build the law ``kind`` for ``model`` at sample period ``ts`` (s) with its tuning."""
    return law_class(kind)(model, ts, **tuning)


__all__ = ["LAWS", "ControlLaw", "TuningError", "TuningSchema", "create_law", "known_kinds",
           "law_class"]
