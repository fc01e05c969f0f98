"""The typed parts of the OPC UA address space (:mod:`runtime.opcua_server`): the loop
ObjectType, the Mode enumeration, engineering units, alarm conditions and the session's user.

* :data:`LOOP_TAGS`: the variables of ``SmcLoopType`` (declared ModellingRule Mandatory,
  instantiated under ``Loops/<loop>`` as ``<loop>.<tag>`` string node ids). SP, WorkingSP, PV
  and OP are ``AnalogItemType`` with ``EngineeringUnits`` (:func:`eu_information`) and
  ``EURange``; Mode has the ``SmcMode`` enumeration DataType (:data:`MODES`, Int32 values).
* :data:`LOOP_METHODS`: the operator commands as methods of ``SmcLoopType``.
* :class:`Conditions`: loop alarms as ``AlarmConditionType`` events on the loop object and
  the Server object, one condition node ``<loop>.Alarm.<name>`` per alarm seen.
* :data:`SESSION_USER`: the user of the request being served (set by the permission
  ruleset, read by the services asyncua calls without a user: Read, Call).
"""

from __future__ import annotations

import contextvars
import copy
import uuid
from datetime import datetime, timezone

from asyncua import ua
from asyncua.common.events import get_event_obj_from_type_node
from asyncua.common.instantiate_util import instantiate
from asyncua.common.node import Node
from asyncua.common.structures104 import new_enum

from runtime.alarms import SEVERITY, Priority
from runtime.opcua_server import LOOP_TYPE, MODE_TYPE

__all__ = ["CEFACT_NAMESPACE", "Conditions", "LOOP_METHODS", "LOOP_TAGS", "MODES", "RATIO_TAGS",
           "SESSION_USER", "add_ratio_tags", "create_types", "eu_information", "eu_ranges", "instantiate_loop",
           "is_writer"]

SESSION_USER: contextvars.ContextVar = contextvars.ContextVar("opcua_session_user", default=None)
"""The asyncua ``User`` of the request in progress (``None`` outside a request)."""

MODES = ("manual", "auto", "cascade")
"""``SmcMode`` values: the enumeration value is the index (manual 0, auto 1, cascade 2)."""

# (tag, snapshot key, variant type name, AnalogItemType); writable tags map to command actions
LOOP_TAGS = [
    ("SP", "sp_target", "Double", True), ("WorkingSP", "sp", "Double", True),
    ("PV", "pv", "Double", True), ("OP", "op", "Double", True),
    ("Mode", "mode", "Int32", False), ("Quality", "quality", "String", False),
    ("Limited", "limited", "Boolean", False), ("Fallback", "fallback", "String", False),
    ("Tracking", "tracking", "Boolean", False),
    ("WatchdogTripped", "watchdog_tripped", "Boolean", False),
    ("AwaitingPV", "awaiting_pv", "Boolean", False),
    ("Alarms", "alarms", "String", False), ("Law", "law", "String", False),
]
LIMIT_TAGS = ["SPLow", "SPHigh", "OPLow", "OPHigh"]
LOOP_WRITABLE = {"SP": "sp", "OP": "output", "Mode": "mode"}

# method -> (command action, input argument name, variant type name, description)
LOOP_METHODS = {
    "SetMode": ("mode", "Mode", "Int32", "SmcMode value: 0 manual, 1 auto, 2 cascade"),
    "SetSetpoint": ("sp", "Setpoint", "Double", "set point target (PV units)"),
    "SetOutput": ("output", "Output", "Double", "manual output (OP units; MANUAL only)"),
    "Acknowledge": ("ack", "Alarm", "String", "alarm name; empty: every alarm of the loop"),
}

# a loop with a ratio station (runtime.ratio) only: tag -> (key of its status["ratio"],
# command action or None: read-only); both AnalogItemType, added to that loop's object
RATIO_TAGS = {"Ratio": ("ratio", "ratio"), "WildFlow": ("wild", None)}


async def add_ratio_tags(obj, name: str, idx: int, cfg) -> dict:
    """``<name>.Ratio`` (AnalogItemType, dimensionless, EURange the ratio limits, writable:
    the operator's ratio through the command path) and ``<name>.WildFlow`` (AnalogItemType,
    the wild flow's value, EURange unbounded, read-only) under the loop object ``obj`` of a
    loop with ``cfg.ratio``; returns ``{node id: action or None}``."""
    lo, hi = cfg.ratio.limits
    out = {}
    for tag, (_key, action) in RATIO_TAGS.items():
        nid = ua.NodeId(f"{name}.{tag}", idx)
        var = await _add_analog(obj, nid, f"{idx}:{tag}", ua.NodeId(ua.ObjectIds.AnalogItemType),
                                prop_rule=False)
        if tag == "Ratio":
            await _write_property(obj, f"{name}.Ratio.EURange", idx, ua.Range(Low=lo, High=hi))
        if action is not None:
            await var.set_writable()
        out[nid] = action
    return out


async def _write_property(obj, nid: str, idx: int, value) -> None:
    await Node(obj.session, ua.NodeId(nid, idx)).write_value(
        ua.Variant(value, ua.VariantType.ExtensionObject))


def is_writer(user) -> bool:
    """An authenticated user (password or certificate), allowed to write and call."""
    from asyncua.crypto.permission_rules import UserRole
    return (user is not None and getattr(user, "role", None) in (UserRole.User, UserRole.Admin)
            and bool(getattr(user, "name", None)))


# ----------------------------------------------------------------------- engineering units
CEFACT_NAMESPACE = "http://www.opcfoundation.org/UA/units/un/cefact"

# unit text -> (UNECE Recommendation 20 common code, description)
_UNECE = {
    "°C": ("CEL", "degree Celsius"), "degC": ("CEL", "degree Celsius"),
    "°F": ("FAH", "degree Fahrenheit"), "degF": ("FAH", "degree Fahrenheit"),
    "K": ("KEL", "kelvin"), "%": ("P1", "percent"),
    "bar": ("BAR", "bar"), "mbar": ("MBR", "millibar"), "Pa": ("PAL", "pascal"),
    "kPa": ("KPA", "kilopascal"), "MPa": ("MPA", "megapascal"),
    "m3/h": ("MQH", "cubic metre per hour"), "m³/h": ("MQH", "cubic metre per hour"),
    "m3": ("MTQ", "cubic metre"), "m³": ("MTQ", "cubic metre"),
    "l": ("LTR", "litre"), "L": ("LTR", "litre"),
    "l/min": ("L2", "litre per minute"), "L/min": ("L2", "litre per minute"),
    "rpm": ("RPM", "revolutions per minute"), "m": ("MTR", "metre"),
    "mm": ("MMT", "millimetre"), "s": ("SEC", "second"), "Hz": ("HTZ", "hertz"),
    "A": ("AMP", "ampere"), "V": ("VLT", "volt"), "W": ("WTT", "watt"),
    "kW": ("KWT", "kilowatt"), "kg": ("KGM", "kilogram"), "kg/s": ("KGS", "kilogram per second"),
}


def eu_information(unit: str) -> ua.EUInformation:
    """EUInformation for a unit text: the UNECE code's UnitId (OPC 10000-8: the code's
    characters as bytes, big end first) where the unit is known, else UnitId -1 with the text
    as DisplayName."""
    known = _UNECE.get(unit.strip())
    if known is None:
        return ua.EUInformation(NamespaceUri=CEFACT_NAMESPACE, UnitId=-1,
                                DisplayName=ua.LocalizedText(unit),
                                Description=ua.LocalizedText(unit))
    code, description = known
    uid = 0
    for ch in code:
        uid = (uid << 8) | ord(ch)
    return ua.EUInformation(NamespaceUri=CEFACT_NAMESPACE, UnitId=uid,
                            DisplayName=ua.LocalizedText(unit.strip()),
                            Description=ua.LocalizedText(description))


def eu_ranges(cfg) -> dict[str, tuple[float, float]]:
    """EURange per analog tag: PV the PV point's engineering span if it has one, else the SP
    limits; SP/WorkingSP the SP limits (an unbounded end takes the PV span's); OP the output
    limits. Ends may be infinite (no limit configured)."""
    pv_span = cfg.pv_range
    sp = (cfg.sp_low, cfg.sp_high)
    if pv_span is not None:
        sp = (pv_span[0] if sp[0] == float("-inf") else sp[0],
              pv_span[1] if sp[1] == float("inf") else sp[1])
    pv = tuple(pv_span) if pv_span is not None else sp
    return {"SP": sp, "WorkingSP": sp, "PV": pv, "OP": (cfg.op_low, cfg.op_high)}


# ----------------------------------------------------------------------- types
def _init_value(vt: str):
    return {"Double": float("nan"), "String": "", "Boolean": False, "Int32": 0}[vt]


async def create_types(server, idx: int):
    """The ``SmcMode`` enumeration and the ``SmcLoopType`` ObjectType (every child Mandatory);
    returns the type's node."""
    mode = await new_enum(server, ua.NodeId(MODE_TYPE, idx), ua.QualifiedName(MODE_TYPE, idx),
                          list(MODES))
    await mode.add_property(ua.NodeId(f"{MODE_TYPE}.EnumStrings", idx),
                            ua.QualifiedName("EnumStrings", 0), ua.Variant(
        [ua.LocalizedText(m) for m in MODES], ua.VariantType.LocalizedText))
    base = server.get_node(ua.ObjectIds.BaseObjectType)
    t = await base.add_object_type(ua.NodeId(LOOP_TYPE, idx), f"{idx}:{LOOP_TYPE}")
    analog = ua.NodeId(ua.ObjectIds.AnalogItemType)
    for tag, _key, vt, is_analog in LOOP_TAGS:
        nid = ua.NodeId(f"{LOOP_TYPE}.{tag}", idx)
        init = [] if tag == "Alarms" else _init_value(vt)
        vtype = getattr(ua.VariantType, vt)
        if tag == "Mode":
            var = await t.add_variable(nid, f"{idx}:{tag}", ua.Variant(init, vtype),
                                       datatype=mode.nodeid)
        elif is_analog:
            var = await _add_analog(t, nid, f"{idx}:{tag}", analog)
        else:
            var = await t.add_variable(nid, f"{idx}:{tag}", ua.Variant(init, vtype))
        if tag == "Alarms":
            await var.write_value_rank(1)
            await var.write_array_dimensions([0])
        if tag in LOOP_WRITABLE:
            await var.set_writable()
        await var.set_modelling_rule(True)
    for tag in LIMIT_TAGS:
        var = await t.add_variable(ua.NodeId(f"{LOOP_TYPE}.{tag}", idx), f"{idx}:{tag}", _nan())
        await var.set_modelling_rule(True)
    tun = await t.add_object(ua.NodeId(f"{LOOP_TYPE}.Tuning", idx), f"{idx}:Tuning")
    await tun.set_modelling_rule(True)
    js = await t.add_variable(ua.NodeId(f"{LOOP_TYPE}.TuningJSON", idx), f"{idx}:TuningJSON", "")
    await js.set_modelling_rule(True)
    for name, (_action, arg, vt, doc) in LOOP_METHODS.items():
        argument = ua.Argument(Name=arg, DataType=mode.nodeid if arg == "Mode"
                               else ua.NodeId(getattr(ua.ObjectIds, vt)),
                               ValueRank=-1, Description=ua.LocalizedText(doc))
        m = await t.add_method(ua.NodeId(f"{LOOP_TYPE}.{name}", idx), f"{idx}:{name}",
                               None, [argument], [])
        await m.set_modelling_rule(True)
    return t


def _nan() -> ua.Variant:
    return ua.Variant(float("nan"), ua.VariantType.Double)


async def _add_analog(parent, nid, bname, analog_type, prop_rule: bool = True):
    """An AnalogItemType variable (Double) with EngineeringUnits and EURange (ModellingRule
    Mandatory with ``prop_rule``: the variable is a type's child)."""
    attrs = ua.VariableAttributes(
        DisplayName=ua.LocalizedText(bname.split(":", 1)[1]), Value=_nan(),
        DataType=ua.NodeId(ua.ObjectIds.Double), ValueRank=-1,
        AccessLevel=ua.AccessLevel.CurrentRead.mask,
        UserAccessLevel=ua.AccessLevel.CurrentRead.mask)
    item = ua.AddNodesItem(
        RequestedNewNodeId=nid, BrowseName=ua.QualifiedName.from_string(bname),
        NodeClass_=ua.NodeClass.Variable, ParentNodeId=parent.nodeid,
        ReferenceTypeId=ua.NodeId(ua.ObjectIds.HasComponent), TypeDefinition=analog_type,
        NodeAttributes=attrs)
    res = (await parent.session.add_nodes([item]))[0]
    res.StatusCode.check()
    var = Node(parent.session, res.AddedNodeId)
    for name, value, dtype in (
            ("EngineeringUnits", eu_information(""), ua.ObjectIds.EUInformation),
            ("EURange", ua.Range(Low=float("-inf"), High=float("inf")), ua.ObjectIds.Range)):
        prop = await var.add_property(
            ua.NodeId(f"{nid.Identifier}.{name}", nid.NamespaceIndex), ua.QualifiedName(name, 0),
            ua.Variant(value, ua.VariantType.ExtensionObject), datatype=ua.NodeId(dtype))
        if prop_rule:
            await prop.set_modelling_rule(True)
    return var


async def instantiate_loop(parent, loop_type, name: str, idx: int):
    """An instance of ``SmcLoopType`` named ``name`` under ``parent`` (children ``<name>.<tag>``,
    analog properties ``<name>.<tag>.EngineeringUnits``/``.EURange``)."""
    nodes = await instantiate(parent, loop_type, nodeid=ua.NodeId(name, idx),
                              bname=ua.QualifiedName(name, idx), dname=ua.LocalizedText(name))
    return nodes[0]


# ----------------------------------------------------------------------- alarms
def severity(alarm_state: dict) -> int:
    """OPC UA Severity (1..1000) of an alarm: its priority's (:data:`runtime.alarms.SEVERITY`;
    critical 900, high 700, medium 500, low 300)."""
    try:
        return SEVERITY[Priority(alarm_state.get("priority", "medium"))]
    except ValueError:
        return SEVERITY[Priority.MEDIUM]



_DERIVED = {ua.ObjectIds.UtcTime: ua.VariantType.DateTime,
            ua.ObjectIds.Duration: ua.VariantType.Double,
            ua.ObjectIds.LocaleId: ua.VariantType.String}


def _variant_type(dtype: ua.NodeId) -> ua.VariantType:
    """The variant type of a DataType node id (asyncua's event fields keep some as node
    ids, which it cannot encode): built-in types by number, the simple derived types
    of the event types by their base, structures as ExtensionObject."""
    if dtype.NamespaceIndex == 0 and isinstance(dtype.Identifier, int):
        if 1 <= dtype.Identifier <= 25:
            return ua.VariantType(dtype.Identifier)
        if dtype.Identifier in _DERIVED:
            return _DERIVED[dtype.Identifier]
    return ua.VariantType.ExtensionObject


def _text(s: str) -> ua.LocalizedText:
    return ua.LocalizedText(s)


class Conditions:
    """The alarm conditions of the loops, from the snapshots' ``alarm_states``.

    Each alarm seen gets a condition node ``<loop>.Alarm.<name>`` (AlarmConditionType, a
    component of the loop object); every change of its state (active, acknowledged) fires an
    AlarmConditionType event (Severity, Message, ActiveState, AckedState, Retain while active
    or unacknowledged, SourceNode the loop object, ConditionId the condition node) to the
    subscribers of the loop object and of the Server object.
    """

    def __init__(self, server, idx: int, loop_nodes: dict[str, ua.NodeId]):
        self._server = server
        self._idx = idx
        self._loop_nodes = loop_nodes
        self._state: dict[tuple[str, str], tuple] = {}      # (loop, alarm) -> last state key
        self._event_id: dict[tuple[str, str], bytes] = {}   # (loop, alarm) -> last EventId
        self._by_node: dict[ua.NodeId, tuple[str, str]] = {}
        self._template = None           # an AlarmConditionType event, made at the first alarm

    def condition_of(self, nid: ua.NodeId) -> tuple[str, str] | None:
        """``(loop, alarm)`` of a condition node id."""
        return self._by_node.get(nid)

    def acked(self, key: tuple[str, str]) -> bool:
        state = self._state.get(key)
        return state is None or state[1]

    def last_event_id(self, key: tuple[str, str]) -> bytes | None:
        return self._event_id.get(key)

    async def update(self, loop: str, alarm_states: dict, wall_time: float) -> None:
        for alarm, st in alarm_states.items():
            key = (loop, alarm)
            state = (bool(st["active"]), bool(st["acknowledged"]),
                     st.get("shelved_until") is not None or bool(st.get("suppressed")),
                     severity(st))
            if self._state.get(key) == state:
                continue
            if key not in self._state:
                await self._add_node(loop, alarm)
            self._state[key] = state
            await self._fire(loop, alarm, state, st.get("message") or "", wall_time)

    async def _add_node(self, loop: str, alarm: str) -> None:
        nid = ua.NodeId(f"{loop}.Alarm.{alarm}", self._idx)
        item = ua.AddNodesItem(
            RequestedNewNodeId=nid, BrowseName=ua.QualifiedName(alarm, self._idx),
            NodeClass_=ua.NodeClass.Object, ParentNodeId=self._loop_nodes[loop],
            ReferenceTypeId=ua.NodeId(ua.ObjectIds.HasComponent),
            TypeDefinition=ua.NodeId(ua.ObjectIds.AlarmConditionType),
            NodeAttributes=ua.ObjectAttributes(DisplayName=_text(alarm),
                                               Description=_text(f"{loop} alarm {alarm}")))
        res = (await self._server.iserver.isession.add_nodes([item]))[0]
        res.StatusCode.check()
        self._by_node[nid] = (loop, alarm)

    async def _fire(self, loop, alarm, state, message, wall_time) -> None:
        active, acked, hidden, sev = state
        source = self._loop_nodes[loop]
        if self._template is None:
            # the event's fields and data types as the type node declares them
            node = Node(self._server.iserver.isession, ua.NodeId(ua.ObjectIds.AlarmConditionType))
            self._template = await get_event_obj_from_type_node(node)
            self._template.add_property("NodeId", None, ua.VariantType.NodeId)   # ConditionId
            types = self._template.data_types
            for name, dt in types.items():
                if isinstance(dt, ua.NodeId):
                    types[name] = _variant_type(dt)
        ev = copy.deepcopy(self._template)
        ev.NodeId = ua.NodeId(f"{loop}.Alarm.{alarm}", self._idx)
        ev.SourceNode = source
        ev.Severity = sev
        ev.SuppressedOrShelved = hidden
        when = datetime.fromtimestamp(wall_time, timezone.utc)
        eid = uuid.uuid4().bytes
        self._event_id[(loop, alarm)] = eid
        ev.EventId = eid
        ev.Time = when
        ev.ReceiveTime = datetime.now(timezone.utc)
        ev.SourceName = loop
        ev.Message = _text(f"{loop} {alarm}: {message}" if active else f"{loop} {alarm} cleared")
        ev.ConditionName = alarm
        ev.BranchId = ua.NodeId()
        ev.Retain = active or not acked
        ev.Quality = ua.StatusCode()
        ev.LastSeverity = sev
        ev.Comment = _text("")
        ev.ClientUserId = ""
        ev.EnabledState = _text("Enabled")
        setattr(ev, "EnabledState/Id", True)
        ev.ActiveState = _text("Active" if active else "Inactive")
        setattr(ev, "ActiveState/Id", active)
        setattr(ev, "ActiveState/TransitionTime", when)
        ev.AckedState = _text("Acknowledged" if acked else "Unacknowledged")
        setattr(ev, "AckedState/Id", acked)
        ev.ConfirmedState = _text("Confirmed")
        setattr(ev, "ConfirmedState/Id", True)
        service = self._server.iserver.isession.subscription_service
        # the loop object's subscribers, then the Server object's (the copy kept for
        # ConditionRefresh is the last one triggered: the Server object's)
        for emitter in (source, ua.NodeId(ua.ObjectIds.Server)):
            e = copy.copy(ev)
            e.emitting_node = emitter
            await service.trigger_event(e)
