"""Drivers chosen by name, as python-can chooses an interface (``can/interfaces/__init__.py``).

``DRIVERS`` maps a config ``kind`` to ``"module:Class"`` (an entry point's form); a module is
imported only when a driver of that kind is created, so a missing optional dependency
(pyserial for Modbus RTU on a serial line, a vendor CAN library) only matters to the configs
that use it. Third-party drivers
register through the entry-point group ``smc_runtime.drivers``::

    [project.entry-points."smc_runtime.drivers"]
    mydevice = "mypackage.driver:MyDriver"

Every kind is configured the same way (``docs/drivers.md``): the class's ``config_schema``
validates its section, ``from_config`` builds the driver from the validated section and a
:class:`~drivers.base.DriverContext`. A plug-in without a ``config_schema`` gets its section
unchecked (its constructor is its only check).

>>> import time
>>> from drivers.base import DriverContext
>>> from drivers.registry import create_driver
>>> d = create_driver("modbus_tcp", {"host": "127.0.0.1", "port": 5020,
...                                  "inputs": [{"name": "level", "register": 0}]},
...                   name="plc", clock=time.monotonic, context=DriverContext(0.1))
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from drivers.base import Driver, DriverContext, DriverInitializationError
from drivers.lazy_registry import LazyRegistry, load_target

__all__ = ["DRIVERS", "ENTRY_POINT_GROUP", "create_driver", "driver_class", "known_kinds"]

DRIVERS: dict[str, str] = {
    "modbus_tcp": "drivers.modbus:ModbusTcpDriver",
    "modbus_rtu": "drivers.modbus:ModbusRtuDriver",  # serial line (needs pyserial)
    "modbus_rtu_tcp": "drivers.modbus:ModbusRtuOverTcpDriver",  # RTU frames over TCP
    "can": "drivers.can:CanDriver",
    "canopen": "drivers.canopen:CanopenDriver",  # CiA 401 analog I/O node (canopen package)
    "sim": "sim_plant.driver:SimDriver",  # in-process simulated plant (sim_plant/driver.py)
}

ENTRY_POINT_GROUP = "smc_runtime.drivers"


_REGISTRY = LazyRegistry("driver kind", DRIVERS, ENTRY_POINT_GROUP)


def known_kinds() -> list[str]:
    """Every kind that :func:`create_driver` accepts: the built-in ones in :data:`DRIVERS`
    order, then the plug-ins, sorted."""
    return _REGISTRY.known()


def driver_class(kind: str) -> type[Driver]:
    """The class registered for ``kind``; ``ValueError`` listing the known kinds otherwise.

    An import failure of the driver's module is a :class:`DriverInitializationError` naming
    the kind (typically a missing optional package).
    """
    target = _REGISTRY.target(kind)
    try:
        found = load_target(target)
    except (ImportError, AttributeError) as exc:
        raise DriverInitializationError(
            f"driver kind {kind!r}: cannot load {target}: {exc}"
        ) from exc
    if not (isinstance(found, type) and issubclass(found, Driver)):
        raise DriverInitializationError(f"driver kind {kind!r}: {target} is not a Driver")
    return found


def create_driver(kind: str, section: Mapping[str, Any], *, name: str,
                  clock: Callable[[], float], context: DriverContext) -> Driver:
    """Build (not open) the driver ``kind`` from its config ``section`` (without ``kind``, as
    validated by the class's ``config_schema``): :meth:`Driver.from_config`. A refused value
    raises :class:`~drivers.base.ConfigKeyError` with its path within ``section``."""
    return driver_class(kind).from_config(dict(section), name=name, clock=clock,
                                          context=context)
