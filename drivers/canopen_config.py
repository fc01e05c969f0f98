"""Config schema of the ``canopen`` kind (:attr:`drivers.canopen.CanopenDriver.config_schema`):
one CiA 401 analog I/O node, its optional EDS/DCF file and PDO layout. ``event_timer``,
``heartbeat_time``, ``heartbeat_timeout`` and ``expect_profile`` may be ``null`` (not written /
no supervision / any profile), as the driver allows. The driver checks the layout against the
points and the EDS."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from drivers.can_config import CanBusSchema
from drivers.point_config import ConfigModel, InputMixin, OutputMixin, PointSchema, Seconds

__all__ = ["CanopenDriverSchema", "CanopenHeartbeatProducer", "CanopenInput", "CanopenOutput",
           "CanopenPdoSchema"]


class CanopenHeartbeatProducer(ConfigModel):
    """The runtime's own heartbeat (``0x700 + node_id``, NMT state OPERATIONAL), sent from
    the scan every ``period`` s: a node consuming it (its object 0x1016) sees the runtime stop."""

    node_id: Annotated[int, Field(ge=1, le=127)]
    period: Annotated[float, Field(ge=0.001, le=65.535, allow_inf_nan=False)]


class CanopenPdoSchema(ConfigModel):
    """One PDO of an explicit CANopen layout: ``channels`` in frame order, 2 bytes each;
    ``cob_id`` defaults to the CiA 301 predefined connection set (PDOs 1-4 only)."""

    number: Annotated[int, Field(ge=1, le=512)]
    cob_id: Annotated[int, Field(ge=1, le=0x7FF)] | None = None
    channels: Annotated[list[Annotated[int, Field(ge=1, le=254)]],
                        Field(min_length=1, max_length=4)]


class _CanopenPoint(PointSchema):
    channel: Annotated[int, Field(ge=1, le=254)]


class CanopenInput(_CanopenPoint, InputMixin):
    """An analog input: sub-index ``channel`` of 0x6401 (INTEGER16)."""


class CanopenOutput(_CanopenPoint, OutputMixin):
    """An analog output: sub-index ``channel`` of 0x6411 (INTEGER16)."""


class CanopenDriverSchema(CanBusSchema):
    """``canopen``: the keys of :class:`drivers.canopen.CanopenDriver` (the bus, then the
    node), with its defaults."""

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
    producer_heartbeat: CanopenHeartbeatProducer | None = None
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
