"""Config schemas of the Modbus kinds (``modbus_tcp``, ``modbus_rtu_tcp``, ``modbus_rtu``):
:attr:`drivers.modbus.ModbusTcpDriver.config_schema` and the others. The driver's constructor
checks what a schema cannot (register overlaps, encodings against scalings, wire times)."""

from __future__ import annotations

import warnings
from typing import Annotated, Literal

from pydantic import Field

from drivers.lockstep_config import ModbusLockstepSchema
from drivers.point_config import ConfigModel, InputMixin, OutputMixin, PointSchema, Seconds

__all__ = ["ModbusInput", "ModbusOutput", "ModbusRtuSchema", "ModbusTcpSchema"]

with warnings.catch_warnings():   # 'register' is a fine field name; pydantic warns
    warnings.simplefilter("ignore")

    class _ModbusPoint(PointSchema):
        register: Annotated[int, Field(ge=0, le=65535)]
        encoding: Literal["int16", "uint16", "int32", "uint32", "float32",
                          "float64"] = "uint16"
        word_order: Literal["big", "little"] = "big"
        byte_order: Literal["big", "little"] = "big"
        device_id: Annotated[int, Field(ge=0, le=255)] | None = None


class ModbusInput(_ModbusPoint, InputMixin):
    table: Literal["input", "holding"] = "input"


class ModbusOutput(_ModbusPoint, OutputMixin):
    table: Literal["holding"] = "holding"


class _ModbusCommon(ConfigModel):
    device_id: Annotated[int, Field(ge=0, le=255)] = 1
    timeout: Seconds = 0.1
    connect_timeout: Seconds = 1.0
    backoff_min: Seconds = 0.1
    backoff_max: Seconds = 10.0
    max_registers: Annotated[int, Field(ge=1, le=125)] = 125
    max_gap: Annotated[int, Field(ge=0, le=125)] = 0
    lockstep: ModbusLockstepSchema | None = None
    inputs: list[ModbusInput] = []
    outputs: list[ModbusOutput] = []


class ModbusTcpSchema(_ModbusCommon):
    """``modbus_tcp`` and ``modbus_rtu_tcp`` (RTU frames through a TCP gateway)."""

    host: str
    port: Annotated[int, Field(ge=1, le=65535)] = 502


class ModbusRtuSchema(_ModbusCommon):
    """``modbus_rtu`` on a serial line."""

    port: str
    baudrate: Annotated[int, Field(ge=50)] = 19200
    parity: Literal["N", "E", "O"] = "N"
    stopbits: Literal[1, 2] = 1
    bytesize: Literal[8] = 8       # Modbus RTU frames are 8 data bits (the driver refuses others)
