"""Config schema of the ``can`` kind (:attr:`drivers.can.CanDriver.config_schema`): the bus,
an optional DBC file and the points, each a DBC signal (``signal``, ``message``) or an inline
one (``id``, ``start``, ``length``, ...). The driver checks the signals against the DBC and
the frames they share."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BeforeValidator, Field

from drivers.lockstep_config import CanLockstepSchema
from drivers.point_config import (
    ConfigModel, InputMixin, Num, OutputMixin, PointSchema, Seconds, int_to_str,
)

__all__ = ["BusChannel", "CanBusSchema", "CanDriverSchema", "CanInput", "CanOutput"]

BusChannel = Annotated[str, BeforeValidator(int_to_str)]
"""A python-can channel: a name (``vcan0``) or a number written as one."""


class CanBusSchema(ConfigModel):
    """The python-can bus of a CAN-based kind (``can``, ``canopen``): ``can.Bus(interface=...,
    channel=..., bitrate=..., **bus_options)``."""

    interface: str = "socketcan"
    channel: BusChannel = "vcan0"
    bitrate: Annotated[int, Field(gt=0)] | None = None
    bus_options: dict[str, Any] = {}


class _CanPoint(PointSchema):
    # DBC signal
    signal: str | None = None
    message: str | int | None = None
    # inline signal
    id: Annotated[int, Field(ge=0, le=0x1FFFFFFF)] | None = None
    extended: bool | None = None
    start: Annotated[int, Field(ge=0, le=63)] | None = None
    length: Annotated[int, Field(ge=1, le=64)] | None = None
    byte_order: Literal["little_endian", "big_endian", "intel", "motorola", "little",
                        "big"] | None = None
    signed: bool | None = None
    scale: Num | None = None
    offset: Num | None = None
    min: Num | None = None
    max: Num | None = None
    dlc: Annotated[int, Field(ge=0, le=8)] | None = None
    initial: Num | None = None
    # ``float: true``: an IEEE 754 signal (length 32 or 64, checked by the driver); the
    # attribute is ``is_float`` because ``float`` would shadow the type in the class body
    is_float: bool | None = Field(default=None, alias="float")


class CanInput(_CanPoint, InputMixin):
    pass


class CanOutput(_CanPoint, OutputMixin):
    pass


class CanDriverSchema(CanBusSchema):
    """``can``: the bus, analog points in CAN frames (the file ``dbc`` relative to the file
    naming it)."""

    dbc: str | None = None
    tx_mode: Literal["cyclic", "on_change"] = "cyclic"
    heartbeat: Seconds = 1.0
    send_timeout: Seconds = 0.01
    lockstep: CanLockstepSchema | None = None
    inputs: list[CanInput] = []
    outputs: list[CanOutput] = []
