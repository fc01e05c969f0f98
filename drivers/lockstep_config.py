"""The schemas of the ``lockstep`` sub-section of a Modbus or CAN driver
(``drivers.X.lockstep``): the fields are the ``KEYS`` of :class:`drivers.lockstep.ModbusLockstep`
and :class:`~drivers.lockstep.CanLockstep`, with their defaults. The checks across its fields
and against the scan period are :func:`drivers.lockstep.lockstep_errors`.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from drivers.point_config import ConfigModel, Seconds

__all__ = ["CanLockstepSchema", "ModbusLockstepSchema"]

Timeout = Annotated[float, Field(gt=0, le=3600, allow_inf_nan=False)]


class ModbusLockstepSchema(ConfigModel):
    """``lockstep`` of a Modbus driver: the tick exchange with the SIL simulator. Registers
    are 0-based; each of the tick and the ack takes two registers (uint32)."""

    tick_register: Annotated[int, Field(ge=0, le=65534)]
    ack_register: Annotated[int, Field(ge=0, le=65534)]
    ack_table: Literal["input", "holding"] = "input"
    period: Seconds
    timeout: Timeout = 2.0
    poll: Annotated[float, Field(gt=0, le=1, allow_inf_nan=False)] = 0.0002


class CanLockstepSchema(ConfigModel):
    """``lockstep`` of a CAN driver. Ids are 11-bit unless ``extended``
    (:func:`drivers.lockstep.lockstep_errors` checks it, and ``tick_id != ack_id``)."""

    tick_id: Annotated[int, Field(ge=0, le=0x1FFFFFFF)]
    ack_id: Annotated[int, Field(ge=0, le=0x1FFFFFFF)]
    extended: bool = False
    period: Seconds
    timeout: Timeout = 2.0
    embed: bool = False
