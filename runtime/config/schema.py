"""The configuration schema (pydantic v2), one model per section, unknown keys rejected.

Every model forbids extra keys (a misspelt key is the most common commissioning error and
must not be ignored) and is *strict*: a number is a YAML number (``1``, ``0.5``, ``1e-3``),
never a string or ``true``; floats must be finite. Units: seconds for every time, engineering
units of the PV point for set points and PV alarms, of the OP point for outputs.

Sections whose content depends on a ``kind`` (drivers) are typed ``Any`` here and validated
by :mod:`runtime.config.validate` against the model of their kind (a kind whose driver class
declares its own ``config_schema``, as ``sim`` does, is validated against that), so an error
points at the key inside the driver instead of at a union of every driver type.

``docs/configuration.md`` documents every key; keep the two in step.
"""

from __future__ import annotations

import re
import warnings
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, BeforeValidator, ConfigDict, Field

__all__ = [
    "AlarmsSchema", "CanDriverSchema", "CanLockstepSchema", "CanopenDriverSchema",
    "CanopenPdoSchema", "ModbusLockstepSchema", "ConfigSchema", "LoopSchema", "ModelSchema",
    "ModbusRtuSchema", "ModbusTcpSchema", "NAME_RE", "RealtimeSchema", "RetainSchema", "ScalingSchema", "ScanSchema",
    "SimSchema", "TaskSchema", "TrendSchema", "DRIVER_SCHEMAS",
    "ControlSocketSchema", "InterfacesSchema", "ModbusViewSchema", "OpcUaSchema", "SystemdSchema",
]

NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_.\-]*$")
"""Names of drivers, points, loops and tasks: a letter or ``_``, then letters, digits, ``_.-``
(no spaces, commas or quotes: they appear in trend files and log lines)."""

Num = Annotated[float, Field(allow_inf_nan=False)]
Seconds = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNeg = Annotated[float, Field(ge=0, allow_inf_nan=False)]


def _nonzero(v: float) -> float:
    if v == 0:
        raise ValueError("must be != 0 (got 0): the gain's sign sets the direction of action")
    return v


NonZero = Annotated[float, Field(allow_inf_nan=False), AfterValidator(_nonzero)]


def _name(v: Any) -> Any:
    if isinstance(v, str) and not NAME_RE.match(v):
        raise ValueError("must start with a letter or '_' and hold only letters, digits and "
                         f"'_', '.', '-' (got {v!r})")
    return v


Name = Annotated[str, BeforeValidator(_name)]

_NAMED_RANGES = {"0-27648": (0.0, 27648.0), "0-32767": (0.0, 32767.0),
                 "0-65535": (0.0, 65535.0)}


def _named_range(v: Any) -> Any:
    if isinstance(v, str):
        if v in _NAMED_RANGES:
            return list(_NAMED_RANGES[v])
        raise ValueError(f"must be [min, max] or one of {', '.join(_NAMED_RANGES)} (got {v!r})")
    return v


def _int_to_str(v: Any) -> Any:
    return str(v) if isinstance(v, int) and not isinstance(v, bool) else v


Pair = Annotated[list[Num], Field(min_length=2, max_length=2)]
"""``[low, high]``: a list of two numbers."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


# ---------------------------------------------------------------------------------- scan
class RealtimeSchema(_Model):
    """Process-level real-time options (:class:`runtime.clock.RealtimeOptions`)."""

    priority: Annotated[int, Field(ge=1, le=99)] | None = None
    cpus: list[Annotated[int, Field(ge=0)]] | None = None
    lock_memory: bool = False
    freeze_gc: bool = False
    required: bool = False


class TaskSchema(_Model):
    """A task runs every ``divisor`` base periods (or every ``period`` s, a multiple of the
    base period), at ``phase`` (0 <= phase < divisor)."""

    divisor: Annotated[int, Field(ge=1)] | None = None
    period: Seconds | None = None
    phase: Annotated[int, Field(ge=0)] = 0


class ScanSchema(_Model):
    period: Seconds
    realtime: RealtimeSchema = RealtimeSchema()
    watchdog_factor: Annotated[float, Field(gt=1, allow_inf_nan=False)] | None = None
    io_budget: Annotated[float, Field(gt=0, le=1, allow_inf_nan=False)] = 0.4
    tasks: dict[Name, TaskSchema] = Field(default_factory=lambda: {"main": TaskSchema()})


# ------------------------------------------------------------------------------- points
class ScalingSchema(_Model):
    """Raw <-> engineering units (:func:`drivers.scaling.scaling_from_config`)."""

    type: Literal["identity", "linear", "4-20mA", "milliamp", "s7"] = "linear"
    raw: Annotated[Pair, BeforeValidator(_named_range)] | None = None
    eu: Pair | None = None
    clamp: bool | None = None
    valid: Pair | None = None
    fault: Pair | None = None
    raw_limits: Pair | None = None
    namur: bool | None = None


class _Point(_Model):
    name: Name
    unit: str = ""
    scaling: ScalingSchema | None = None


class _InputMixin(_Model):
    max_age: Seconds | None = None


class _OutputMixin(_Model):
    safe_value: Num | None = None


with warnings.catch_warnings():   # 'register' is a fine field name; pydantic warns
    warnings.simplefilter("ignore")

    class _ModbusPoint(_Point):
        register: Annotated[int, Field(ge=0, le=65535)]
        encoding: Literal["int16", "uint16", "int32", "uint32", "float32",
                          "float64"] = "uint16"
        word_order: Literal["big", "little"] = "big"
        byte_order: Literal["big", "little"] = "big"
        device_id: Annotated[int, Field(ge=0, le=255)] | None = None


class ModbusInput(_ModbusPoint, _InputMixin):
    table: Literal["input", "holding"] = "input"


class ModbusOutput(_ModbusPoint, _OutputMixin):
    table: Literal["holding"] = "holding"


class _CanPoint(_Point):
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


class CanInput(_CanPoint, _InputMixin):
    pass


class CanOutput(_CanPoint, _OutputMixin):
    pass


# ------------------------------------------------------------------------------ drivers
class _Driver(_Model):
    kind: str


class ModbusLockstepSchema(_Model):
    """``lockstep`` of a Modbus driver: the tick exchange with the SIL simulator
    (:class:`drivers.lockstep.ModbusLockstep`, whose ``KEYS`` these fields are). Registers
    are 0-based; each of the tick and the ack takes two registers (uint32)."""

    tick_register: Annotated[int, Field(ge=0, le=65534)]
    ack_register: Annotated[int, Field(ge=0, le=65534)]
    ack_table: Literal["input", "holding"] = "input"
    period: Seconds
    timeout: Annotated[float, Field(gt=0, le=3600, allow_inf_nan=False)] = 2.0
    poll: Annotated[float, Field(gt=0, le=1, allow_inf_nan=False)] = 0.0002


class CanLockstepSchema(_Model):
    """``lockstep`` of a CAN driver (:class:`drivers.lockstep.CanLockstep`, whose ``KEYS``
    these fields are). Ids are 11-bit unless ``extended`` (checked with the position by the
    validator, as ``tick_id != ack_id``)."""

    tick_id: Annotated[int, Field(ge=0, le=0x1FFFFFFF)]
    ack_id: Annotated[int, Field(ge=0, le=0x1FFFFFFF)]
    extended: bool = False
    period: Seconds
    timeout: Annotated[float, Field(gt=0, le=3600, allow_inf_nan=False)] = 2.0
    embed: bool = False


class _ModbusCommon(_Driver):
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
    port: str
    baudrate: Annotated[int, Field(ge=50)] = 19200
    parity: Literal["N", "E", "O"] = "N"
    stopbits: Literal[1, 2] = 1
    bytesize: Literal[8] = 8       # Modbus RTU frames are 8 data bits (the driver refuses others)


class CanDriverSchema(_Driver):
    interface: str = "socketcan"
    channel: Annotated[str, BeforeValidator(_int_to_str)] = "vcan0"
    bitrate: Annotated[int, Field(gt=0)] | None = None
    bus_options: dict[str, Any] = {}
    dbc: str | None = None
    tx_mode: Literal["cyclic", "on_change"] = "cyclic"
    heartbeat: Seconds = 1.0
    send_timeout: Seconds = 0.01
    lockstep: CanLockstepSchema | None = None
    inputs: list[CanInput] = []
    outputs: list[CanOutput] = []


class CanopenPdoSchema(_Model):
    """One PDO of an explicit CANopen layout: ``channels`` in frame order, 2 bytes each;
    ``cob_id`` defaults to the CiA 301 predefined connection set (PDOs 1-4 only)."""

    number: Annotated[int, Field(ge=1, le=512)]
    cob_id: Annotated[int, Field(ge=1, le=0x7FF)] | None = None
    channels: Annotated[list[Annotated[int, Field(ge=1, le=254)]],
                        Field(min_length=1, max_length=4)]


class _CanopenPoint(_Point):
    channel: Annotated[int, Field(ge=1, le=254)]


class CanopenInput(_CanopenPoint, _InputMixin):
    """An analog input: sub-index ``channel`` of 0x6401 (INTEGER16)."""


class CanopenOutput(_CanopenPoint, _OutputMixin):
    """An analog output: sub-index ``channel`` of 0x6411 (INTEGER16)."""


class CanopenDriverSchema(_Driver):
    """``canopen``: one CiA 401 analog I/O node (:class:`drivers.canopen.CanopenDriver`).
    ``event_timer``, ``heartbeat_time``, ``heartbeat_timeout`` and ``expect_profile`` may be
    ``null`` (not written / no supervision / any profile), as the driver allows."""

    interface: str = "socketcan"
    channel: Annotated[str, BeforeValidator(_int_to_str)] = "vcan0"
    bitrate: Annotated[int, Field(gt=0)] | None = None
    bus_options: dict[str, Any] = {}
    node_id: Annotated[int, Field(ge=1, le=127)]
    eds: str | None = None
    tpdos: list[CanopenPdoSchema] | None = None
    rpdos: list[CanopenPdoSchema] | None = None
    configure: bool = True
    transmission_type: Annotated[int, Field(ge=0, le=255)] = 255
    event_timer: Annotated[float, Field(ge=0, le=65.535, allow_inf_nan=False)] | None = 0.1
    heartbeat_time: Annotated[float, Field(ge=0.001, le=65.535,
                                           allow_inf_nan=False)] | None = 0.1
    heartbeat_timeout: Seconds | None = 0.5
    check_device: bool = True
    expect_profile: Annotated[int, Field(ge=0, le=0xFFFF)] | None = 401
    start_node: bool = True
    sdo_timeout: Seconds = 0.3
    restart_backoff: Seconds = 1.0
    tx_mode: Literal["cyclic", "on_change"] = "cyclic"
    tx_period: Seconds = 1.0
    send_timeout: Seconds = 0.01
    inputs: list[CanopenInput] = []
    outputs: list[CanopenOutput] = []


DRIVER_SCHEMAS: dict[str, type[_Driver]] = {
    "modbus_tcp": ModbusTcpSchema,
    "modbus_rtu_tcp": ModbusTcpSchema,
    "modbus_rtu": ModbusRtuSchema,
    "can": CanDriverSchema,
    "canopen": CanopenDriverSchema,
}


# -------------------------------------------------------------------------------- loops
class ModelSchema(_Model):
    """Reduced process model, eq (1) FOPTD or eq (2) IFOPTD of the paper."""

    kind: Literal["foptd", "ifoptd"]
    gain: NonZero
    tau: Seconds
    dead_time: NonNeg


class AlarmsSchema(_Model):
    pv_high: Num | None = None
    pv_low: Num | None = None
    deviation: Annotated[float, Field(gt=0, allow_inf_nan=False)] | None = None
    deadband: NonNeg = 0.0
    output_limited: bool = True


class LoopSchema(_Model):
    law: str
    model: ModelSchema
    tuning: Any = "auto"
    tuner_options: dict[str, Num | str] = {}
    pv: Name
    op: Name
    sp_source: str | None = None
    task: Name = "main"
    op_low: Num | None = None
    op_high: Num | None = None
    op_rate: Annotated[float, Field(gt=0, allow_inf_nan=False)] | None = None
    sp_low: Num | None = None
    sp_high: Num | None = None
    sp_ramp: Annotated[float, Field(gt=0, allow_inf_nan=False)] | None = None
    pv_filter: NonNeg = 0.0
    bad_pv_action: Literal["hold", "safe", "manual"] = "hold"
    safe_output: Num | None = None
    auto_return: NonNeg | None = None
    startup_grace: NonNeg = 0.0
    sp_track_pv_in_manual: bool = False
    initial_mode: Literal["manual", "auto", "cascade"] = "manual"
    initial_sp: Num = 0.0
    initial_output: Num = 0.0
    alarms: AlarmsSchema = AlarmsSchema()


# ------------------------------------------------------------------- retain and trend
class RetainSchema(_Model):
    path: str
    period: Seconds = 10.0
    cold_start: bool = False
    backup: bool = True
    fsync: bool = True


class TrendSchema(_Model):
    path: str
    max_bytes: Annotated[int, Field(ge=0)] = 10 * 1024 * 1024
    backups: Annotated[int, Field(ge=1)] = 5
    flush_every: Seconds | None = 1.0


class SimSchema(_Model):
    """Defaults of ``smcrt sim`` for this configuration."""

    scenario: str | None = None
    duration: Seconds | None = None


# ---------------------------------------------------------------------- interfaces
Port = Annotated[int, Field(ge=0, le=65535)]


class ControlSocketSchema(_Model):
    """The local control socket (:class:`runtime.control.ControlServer`); ``path`` defaults
    to :func:`runtime.control.default_socket_path` (``/run/smcrt/control.sock`` for root)."""

    path: str | None = None


class OpcUaSchema(_Model):
    """The OPC UA server (:class:`runtime.opcua_server.OpcUaServer`)."""

    host: str = "127.0.0.1"
    port: Port = 4840
    users_file: str | None = None
    certificate: str | None = None
    private_key: str | None = None
    certificate_users: dict[str, str] = {}
    security: Annotated[list[Literal["none", "sign", "sign_encrypt"]],
                        Field(min_length=1)] = ["none"]
    allow_anonymous: bool = True
    publish_interval: Seconds = 0.5
    write_timeout: Seconds = 2.0
    namespace: str = "urn:smc-runtime"
    application_uri: str = "urn:smc-runtime:server"


class ModbusViewSchema(_Model):
    """The Modbus TCP server view (:class:`runtime.modbus_view.ModbusView`)."""

    host: str = "127.0.0.1"
    port: Port = 5020
    device_id: Annotated[int, Field(ge=1, le=247)] = 1
    allow: list[str] = ["127.0.0.1"]
    writable: dict[Name, list[Literal["sp", "mode", "output"]]] = {}
    word_order: Literal["big", "little"] = "big"
    publish_interval: Seconds = 0.5
    write_timeout: Seconds = 2.0


class SystemdSchema(_Model):
    """sd_notify (:mod:`runtime.notify`): READY/STOPPING/STATUS when ``$NOTIFY_SOCKET`` is
    set, WATCHDOG=1 per healthy batch when systemd set ``$WATCHDOG_USEC`` (``watchdog``)."""

    notify: bool = True
    watchdog: bool = True
    status_interval: Seconds | None = None


class InterfacesSchema(_Model):
    """Operator interfaces started by ``smcrt run`` (none by default)."""

    control_socket: ControlSocketSchema | None = None
    opcua: OpcUaSchema | None = None
    modbus_view: ModbusViewSchema | None = None
    systemd: SystemdSchema | None = None


class ConfigSchema(_Model):
    description: str = ""
    scan: ScanSchema
    drivers: Annotated[dict[Name, Any], Field(min_length=1)]
    loops: dict[Name, LoopSchema] = {}
    retain: RetainSchema | None = None
    trend: TrendSchema | None = None
    sim: SimSchema | None = None
    interfaces: InterfacesSchema | None = None


