"""The one lookup behind every plug-in table: drivers, control laws, interfaces, tuning rules.

python-can's way (``can.interfaces.BACKENDS``): a built-in kind names its class as a string
``"module:attr"``, so the module (and any optional package it needs) is imported only when a
configuration asks for that kind; third-party kinds register through an entry-point group::

    [project.entry-points."smc_runtime.drivers"]
    mybus = "mypackage.bus:MyBusDriver"

Each table keeps its own checks of what it found (a :class:`~drivers.base.Driver`, a
:class:`~runtime.laws.base.ControlLaw`, ...) and its own error types; this module only finds
and imports.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping

__all__ = ["LazyRegistry", "load_target"]


def load_target(target: str) -> object:
    """The object ``"module:attr"`` names, its module imported now. ``ImportError`` or
    ``AttributeError`` (unchanged) when it cannot be loaded."""
    module, _, attr = target.partition(":")
    return getattr(importlib.import_module(module), attr)


class LazyRegistry:
    """Kinds -> ``"module:attr"``: the built-in table ``builtins`` (read live, in its order)
    and the entry points of ``group`` (read on each lookup, after the built-ins, sorted; a
    plug-in never replaces a built-in). ``what`` names a kind in errors (``"law kind"``)."""

    def __init__(self, what: str, builtins: Mapping[str, str], group: str) -> None:
        self.what = what
        self.builtins = builtins
        self.group = group

    def plugins(self) -> dict[str, str]:
        """The entry points of the group: name -> ``"module:attr"``."""
        from importlib.metadata import entry_points     # only when a plug-in may be asked for

        return {ep.name: ep.value for ep in entry_points(group=self.group)}

    def known(self) -> list[str]:
        """Every kind: the built-in ones in table order, then the plug-ins, sorted."""
        return list(self.builtins) + sorted(set(self.plugins()) - set(self.builtins))

    def target(self, kind: str) -> str:
        """``"module:attr"`` registered for ``kind``; ``ValueError`` listing the known kinds
        otherwise (``unknown law kind 'x'; known: ...``)."""
        target = self.builtins.get(kind) or self.plugins().get(kind)
        if target is None:
            raise ValueError(f"unknown {self.what} {kind!r}; known: {', '.join(self.known())}")
        return target
