"""Validation of a loaded document: schema, cross-references, laws and drivers built once.

:func:`load_config` = :func:`runtime.config.loader.load_yaml` + :func:`validate_document`.
Every problem found becomes an :class:`~runtime.config.loader.Issue` with the file, line,
column and key path of the offending text; all of them are raised together in one
:class:`~runtime.config.loader.ConfigError`. Sections are validated independently, so an error
in one loop does not hide the errors of the others; checks that need a section that failed are
skipped (they would only repeat the first error).

Checks beyond the schema:

* drivers, every kind the same way through :mod:`drivers.registry`: the section validated by
  the kind's own ``config_schema``, then a trial driver built (never opened) by its
  ``from_config`` with its own checks (register overlaps, DBC signals, scaling ranges, the
  ``lockstep`` section against ``scan.period``, files that must exist); their errors are
  placed from the path the driver's :class:`~drivers.base.ConfigKeyError` carries;
* point names are unique across all drivers (they are the process image's signal names);
* a task's period is a whole multiple of the base scan period; ``phase < divisor``;
* each loop: law kind known; the model kind one the law's class declares (``model_kinds``:
  ``spsmc``/``mm99`` need IFOPTD); PV an input, OP an output of some driver (and no other
  loop writes that output); the cascade source an input or ``loop:NAME`` of another loop,
  with no cascade cycle; limits ordered; safe and initial values inside the limits; the
  model's dead time at most :data:`MAX_DEAD_TIME_SAMPLES` periods of the loop; the tuning
  keys those of the law's ``tuning_schema()`` and the ``tuner_options`` those of its tuning
  rule (unknown ones at their key, with a suggestion); the tuning (numbers, or ``auto`` from
  :func:`runtime.tuning.tune`) accepted by the law's constructor, which is called once at the
  loop's period: its :class:`~runtime.laws.base.TuningError` is placed at the key it carries;
* ``retain``/``trend``: the directory of the file exists;
* ``interfaces``: each kind through the registry of :mod:`runtime.interfaces` (unknown kinds
  refused at their key): its own schema and checks, and every loop it names exists
  (``modbus_view.writable``).
"""

from __future__ import annotations

import math
import re
import sys
import time
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ValidationError

from drivers.base import DriverContext
from drivers.point_config import suggest
from runtime.config.loader import ConfigError, Document, Issue, Path_, apply_overrides, load_yaml
from runtime.config.schema import (
    NAME_RE, AlarmJournalSchema, ConfigSchema, LoopSchema, RetainSchema, ScanSchema,
    SelectorSchema, SimSchema, TrendSchema,
)
from runtime.models import MAX_DEAD_TIME_SAMPLES, ProcessModel

__all__ = ["Config", "DriverSpec", "LoopSpec", "load_config", "validate_document",
           "pydantic_issues", "validate_model"]


# ------------------------------------------------------------------------ results
@dataclass
class DriverSpec:
    """A validated driver: its kind, its section as validated (without ``kind``; what
    :func:`drivers.registry.create_driver` takes) and the names of its points."""

    name: str
    kind: str
    section: dict
    inputs: list[str]
    outputs: list[str]
    lockstep: dict | None = None
    """The driver's ``lockstep`` mapping (Modbus, CAN), ``None`` without one."""
    plant: Any = None
    """The trial driver's ``simulated_plant`` (``sensors``, ``actuators``, ``fresh()``), for
    scenarios checked against the configuration; ``None`` for field drivers."""


@dataclass
class LoopSpec:
    name: str
    schema: LoopSchema
    model: ProcessModel
    tuning: dict
    tuning_sources: dict       # key -> "config" or the tuning rule (e.g. "eq 19")
    task: str
    period: float
    #: gain schedule sets (runtime.gain_schedule): (below or None, model, tuning) each
    schedule: tuple = ()


@dataclass
class Config:
    """A valid configuration, ready for :func:`runtime.config.build.build`."""

    path: str
    doc: Document
    schema: ConfigSchema
    drivers: dict[str, DriverSpec]
    loops: dict[str, LoopSpec]
    tasks: dict[str, tuple[int, int]]      # name -> (divisor, phase)

    @property
    def period(self) -> float:
        return self.schema.scan.period

    def resolve(self, path: Path_, value: str) -> Path:
        """A file name written at ``path``, relative to the directory of the file holding it."""
        return resolve_file(self.doc, path, value)

    def driver_context(self, name: str) -> DriverContext:
        """The :class:`~drivers.base.DriverContext` of driver ``name``."""
        return _driver_context(self.doc, name, self.period)

    def summary(self) -> dict:
        n_in = sum(len(d.inputs) for d in self.drivers.values())
        n_out = sum(len(d.outputs) for d in self.drivers.values())
        return {
            "drivers": {n: d.kind for n, d in self.drivers.items()},
            "points": {"inputs": n_in, "outputs": n_out},
            "loops": {n: {"law": s.schema.law, "task": s.task, "period": s.period,
                          "pv": s.schema.pv,
                          "op": s.schema.op or [e.output for e in s.schema.split or ()]}
                      for n, s in self.loops.items()},
            "tasks": {n: {"divisor": d, "phase": p, "period": d * self.period}
                      for n, (d, p) in self.tasks.items()},
            "scan_period": self.period,
            "files": list(self.doc.files),
        }


def resolve_file(doc: Document, path: Path_, value: str) -> Path:
    """The file name ``value`` written at ``path`` of ``doc``, relative to the directory of
    the file holding it (absolute names as they are)."""
    p = Path(value)
    return p if p.is_absolute() else Path(doc.source_file(path)).parent / p


def _driver_context(doc: Document, name: str, scan_period: float) -> DriverContext:
    """What driver ``name``'s ``from_config`` may know: the scan period, and file names of its
    section resolved relative to the file holding them."""
    return DriverContext(scan_period,
                         lambda path, value: resolve_file(doc, ("drivers", name) + tuple(path), value))


def _located(exc: Exception) -> list[tuple[tuple, str]]:
    """``(path within the section, message)`` of each error a driver's ``from_config``
    raised: from a :class:`~drivers.base.ConfigKeyError` (or any ``ValueError`` with a tuple
    ``path``), else the whole section with the exception's text."""
    errors = getattr(exc, "errors", None)
    if isinstance(errors, tuple) and errors:
        return [(tuple(e.path), e.message) for e in errors]
    path = getattr(exc, "path", None)
    if isinstance(exc, ValueError) and isinstance(path, tuple):
        return [(path, str(getattr(exc, "message", None) or exc))]
    return [((), str(exc))]
def _where_written(data: Any, value: str, path: Path_ = ()) -> Path_ | None:
    """The key path of the first string ``value`` in ``data`` (mappings and lists, in
    order); ``None`` when it is not there."""
    if data == value:
        return path
    items = data.items() if isinstance(data, dict) else enumerate(data) \
        if isinstance(data, list) else ()
    for k, v in items:
        found = _where_written(v, value, path + (k,))
        if found is not None:
            return found
    return None


# --------------------------------------------------------------- pydantic -> issues
def _show(v: Any) -> str:
    if isinstance(v, dict):
        return "a mapping"
    if isinstance(v, list):
        return "a list"
    if isinstance(v, str):
        return repr(v)
    if v is None:
        return "nothing (null)"
    if isinstance(v, bool):
        return "true" if v else "false"
    return str(v)


def _unwrap(t: Any) -> Any:
    while True:
        origin = typing.get_origin(t)
        if origin is typing.Annotated:
            t = typing.get_args(t)[0]
        elif origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
            args = [a for a in typing.get_args(t) if a is not type(None)]
            models = [a for a in args if isinstance(a, type) and issubclass(a, BaseModel)]
            t = models[0] if models else args[0]
        else:
            return t


def _fields_at(cls: type[BaseModel], loc: tuple) -> list[str] | None:
    t: Any = cls
    for c in loc:
        t = _unwrap(t)
        if isinstance(t, type) and issubclass(t, BaseModel):
            f = t.model_fields.get(c) if isinstance(c, str) else None
            if f is None:
                return None
            t = f.annotation
        elif typing.get_origin(t) in (list, dict, tuple):
            t = typing.get_args(t)[-1]
        else:
            return None
    t = _unwrap(t)
    return list(t.model_fields) if isinstance(t, type) and issubclass(t, BaseModel) else None


_HINTS = {
    "safe_value": " (safe_value is a key of outputs)",
    "on_stop": " (on_stop is a key of outputs)",
    "max_age": " (max_age is a key of inputs)",
    "include": " (include device maps with the tag: KEY: !include FILE.yaml)",
}


def _message(err: dict) -> str:
    typ, ctx, inp = err["type"], err.get("ctx") or {}, err.get("input")
    got = f" (got {_show(inp)})"
    simple = {
        "float_type": "must be a number", "int_type": "must be an integer",
        "int_from_float": "must be an integer", "string_type": "must be a string",
        "bool_type": "must be true or false", "list_type": "must be a list",
        "tuple_type": "must be a list [a, b]", "dict_type": "must be a mapping",
        "model_type": "must be a mapping", "finite_number": "must be a finite number",
        "model_attributes_type": "must be a mapping",
    }
    if typ in simple:
        return simple[typ] + got
    if typ in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        op = {"greater_than": ">", "greater_than_equal": ">=", "less_than": "<",
              "less_than_equal": "<="}[typ]
        bound = next(iter(ctx.values()))
        bound = int(bound) if isinstance(bound, float) and bound.is_integer() else bound
        return f"must be {op} {bound}{got}"
    if typ == "literal_error":
        return f"must be one of {ctx.get('expected', '')}{got}"
    if typ == "too_short":
        if err["loc"] and isinstance(inp, list) and ctx.get("field_type") == "Tuple":
            return f"must be a list of {ctx.get('min_length')} numbers{got}"
        return f"needs at least {ctx.get('min_length')} item(s){got}"
    if typ == "too_long":
        return f"takes at most {ctx.get('max_length')} item(s){got}"
    if typ == "value_error":
        return str(ctx.get("error", err["msg"]))
    return err["msg"][0].lower() + err["msg"][1:] + got


def pydantic_issues(exc: ValidationError, cls: type[BaseModel], data: Any, prefix: Path_,
                    doc: Document) -> list[Issue]:
    """Translate a pydantic error into issues with positions.

    Union members add their type tag to the error location (``message.str``); such components
    are recognised because the data has no key of that name there, and dropped (the messages
    of the members are joined with "or")."""
    merged: dict[tuple, list[str]] = {}
    kinds: dict[tuple, str] = {}
    for err in exc.errors(include_url=False):
        loc, d = [], data
        raw = tuple(err["loc"])
        for i, c in enumerate(raw):
            last = i == len(raw) - 1
            if isinstance(d, dict) and (c in d or (last and err["type"] == "missing")):
                loc.append(c)
                d = d.get(c)
            elif isinstance(d, list) and isinstance(c, int) and 0 <= c < len(d):
                loc.append(c)
                d = d[c]
            elif isinstance(d, dict) and last:
                loc.append(c)
            # else: a union tag; skip
        key = tuple(loc)
        kinds.setdefault(key, err["type"])
        if err["type"] == "extra_forbidden":
            allowed = _fields_at(cls, key[:-1]) or []
            msg = "unknown key" + (suggest(key[-1], allowed) or _HINTS.get(str(key[-1]), ""))
        elif err["type"] == "missing":
            msg = "required key is missing"
        else:
            msg = _message(err)
        merged.setdefault(key, [])
        if msg not in merged[key]:
            merged[key].append(msg)
    out = []
    for key, msgs in merged.items():
        path = tuple(prefix) + key
        if kinds[key] == "missing":
            mark = doc.mark(path[:-1])
        else:
            mark = doc.mark(path, key=kinds[key] == "extra_forbidden")
        out.append(Issue(path, " or ".join(msgs), mark))
    return out


def validate_model(cls: type[BaseModel], data: Any, prefix: Path_, doc: Document,
                   issues: list[Issue]):
    """``cls.model_validate(data)``, or ``None`` with the errors appended to ``issues``."""
    try:
        return cls.model_validate(data)
    except ValidationError as exc:
        issues.extend(pydantic_issues(exc, cls, data, prefix, doc))
        return None


# ------------------------------------------------------------------------ validator
_FLOAT_MAX = sys.float_info.max


class _Validator:
    def __init__(self, doc: Document):
        self.doc = doc
        self.issues: list[Issue] = []
        self.bad_tasks: set[str] = set()
        self.members: dict[str, str] = {}     # loop -> its selector
        self.writers: dict[str, str] = {}     # output point -> who writes it

    def err(self, path: Path_, message: str, *, key: bool = False) -> None:
        self.issues.append(Issue(tuple(path), message, self.doc.mark(path, key=key)))

    # -- top level --------------------------------------------------------------------------
    def run(self) -> Config | None:
        data = self.doc.data
        if not isinstance(data, dict):
            self.err((), "a configuration is a mapping with the sections scan, drivers, loops "
                         f"(got {_show(data)})")
            return None
        allowed = list(ConfigSchema.model_fields)
        for k in data:
            if k not in allowed:
                self.err((k,), "unknown section" + suggest(k, allowed), key=True)
        for k in ("scan", "drivers"):
            if k not in data:
                self.err((k,), "required section is missing")
        if "description" in data and not isinstance(data["description"], str):
            self.err(("description",), f"must be a string (got {_show(data['description'])})")
        scan = validate_model(ScanSchema, data["scan"], ("scan",), self.doc, self.issues) \
            if "scan" in data else None
        tasks = self.tasks(scan) if scan else None
        drivers = self.drivers(data.get("drivers"), scan) if "drivers" in data else None
        loops = data.get("loops", {})
        if loops is None:
            loops = {}
        if not isinstance(loops, dict):
            self.err(("loops",), f"must be a mapping of loop names to loops (got {_show(loops)})")
            loops = {}
        loop_schemas = {}
        for name, body in loops.items():
            if not NAME_RE.match(name):
                self.err(("loops", name), "loop names start with a letter or '_' and hold "
                                          "only letters, digits, '_', '.', '-'", key=True)
            s = validate_model(LoopSchema, body, ("loops", name), self.doc, self.issues)
            if s is not None:
                loop_schemas[name] = s
        selectors = self.selector_schemas(data)
        self.members = {m: n for n, sel in selectors.items() for m in sel.loops}
        specs = {}
        if scan is not None and tasks is not None:
            specs = self.loops(loop_schemas, scan, tasks, drivers)
        self.selectors(selectors, loop_schemas, loops, drivers)
        retain = self.file_section("retain", RetainSchema, data)
        trend = self.file_section("trend", TrendSchema, data)
        journal = self.file_section("alarm_journal", AlarmJournalSchema, data)
        sim = None
        if data.get("sim") is not None:
            sim = validate_model(SimSchema, data["sim"], ("sim",), self.doc, self.issues)
            if sim is not None and sim.scenario is not None:
                f = Path(sim.scenario)
                if not f.is_absolute():
                    f = Path(self.doc.source_file(("sim", "scenario"))).parent / f
                if not f.is_file():
                    self.err(("sim", "scenario"), f"scenario file {str(f)!r} does not exist")
        heartbeat = self.heartbeat(data, drivers, loop_schemas)
        interfaces = self.interfaces(data)
        if self.issues:
            return None
        schema = ConfigSchema.model_construct(
            description=data.get("description", ""), scan=scan, drivers=dict(data["drivers"]),
            loops=loop_schemas, selectors=selectors or None, retain=retain, trend=trend, alarm_journal=journal, sim=sim,
            heartbeat=heartbeat,
            interfaces=interfaces)
        return Config(self.doc.file, self.doc, schema, drivers or {}, specs, tasks or {})

    def selector_schemas(self, data: dict) -> dict[str, SelectorSchema]:
        """The ``selectors`` section, each selector against :class:`SelectorSchema`."""
        body = data.get("selectors")
        if body is None:
            return {}
        if not isinstance(body, dict):
            self.err(("selectors",), "must be a mapping of selector names to {select, loops, "
                                     f"output}} (got {_show(body)})")
            return {}
        out = {}
        for name, sel in body.items():
            s = validate_model(SelectorSchema, sel, ("selectors", name), self.doc, self.issues)
            if s is not None:
                out[name] = s
        return out

    def selectors(self, selectors: dict[str, SelectorSchema], schemas: dict[str, LoopSchema],
                  written: dict, drivers: dict[str, DriverSpec] | None) -> None:
        """Each selector (:mod:`runtime.selector`): its loops exist, are in no other selector,
        have no ``op``/``split``/``track`` and share a task; its output is an output point no
        loop writes."""
        owner: dict[str, str] = {}
        outputs = {o: d.name for d in (drivers or {}).values() for o in d.outputs}
        inputs = {i: d.name for d in (drivers or {}).values() for i in d.inputs}
        for name, sel in selectors.items():
            p = ("selectors", name)
            tasks = set()
            if name in written:
                self.err(p, f"selector name {name!r} is a loop's name (the trend and the "
                            "status name both)", key=True)
            for i, loop in enumerate(sel.loops):
                where = p + ("loops", i)
                if loop not in written:
                    self.err(where, f"unknown loop {loop!r}" + suggest(loop, written)
                             + (f"; loops: {', '.join(written)}" if written else "; no loops"))
                    continue
                if loop in owner:
                    self.err(where, f"loop {loop!r} is already in selector {owner[loop]!r}")
                    continue
                owner[loop] = name
                s = schemas.get(loop)
                if s is None:
                    continue
                for key in ("op", "split", "track"):
                    if getattr(s, key) is not None:
                        self.err(("loops", loop, key), f"not given for a loop of selector "
                                 f"{name!r}: the selector writes {sel.output!r} from its "
                                 "loops' outputs" + (" and tracks them" if key == "track"
                                                     else ""))
                tasks.add(s.task)
            if len(tasks) > 1:
                self.err(p + ("loops",), f"the loops of a selector run in one task (got "
                                         f"{', '.join(sorted(tasks))})")
            if drivers is not None:
                if self.signal(p + ("output",), sel.output, outputs, inputs, want="output"):
                    if sel.output in self.writers:
                        self.err(p + ("output",), f"output {sel.output!r} is already written "
                                 f"by {self.writers[sel.output]}: one writer per signal")
                    self.writers.setdefault(sel.output, f"selector {name!r}")

    def heartbeat(self, data: dict, drivers: dict[str, DriverSpec] | None,
                  loops: dict[str, LoopSchema]) -> dict | None:
        """The ``heartbeat`` section (:mod:`runtime.heartbeat` checks it against the
        drivers and loops)."""
        from runtime.heartbeat import HeartbeatSchema, check_heartbeats

        body = data.get("heartbeat")
        if body is None:
            return None
        if not isinstance(body, dict) or not body:
            self.err(("heartbeat",), "must be a mapping of driver names to {output, kind, "
                                     f"every, modulo}} (got {_show(body)})")
            return None
        out = {}
        for dname, hb in body.items():
            s = validate_model(HeartbeatSchema, hb, ("heartbeat", dname), self.doc, self.issues)
            if s is not None:
                out[dname] = s
        if drivers is not None:
            for path, msg, key in check_heartbeats(out, drivers, loops):
                self.err(("heartbeat",) + path, msg, key=key)
        return out

    def interfaces(self, data: dict) -> dict[str, BaseModel] | None:
        """The ``interfaces`` section (operator interfaces of ``smcrt run``): each key an
        interface kind of :mod:`runtime.interfaces`, validated against its kind's
        ``config_schema`` and ``check_config``; every loop it names must exist. ``null``
        sections are left out."""
        from runtime.interfaces import interface_class, known_kinds

        section = data.get("interfaces")
        if section is None:
            return None
        if not isinstance(section, dict):
            self.err(("interfaces",), f"must be a mapping (got {_show(section)})")
            return None
        kinds = known_kinds()
        loops = data.get("loops") if isinstance(data.get("loops"), dict) else {}
        out = {}
        for kind, body in section.items():
            p = ("interfaces", kind)
            if kind not in kinds:
                self.err(p, "unknown key" + suggest(kind, kinds), key=True)
                continue
            if body is None:
                continue
            try:
                cls = interface_class(kind)
            except (ImportError, TypeError) as exc:
                self.err(p, str(exc), key=True)
                continue
            s = validate_model(cls.config_schema, body, p, self.doc, self.issues)
            if s is None:
                continue
            try:
                cls.check_config(s)
            except ValueError as exc:
                self.err(p + tuple(getattr(exc, "path", ())), getattr(exc, "message", str(exc)))
                continue
            for loop, why in cls.loop_name_clashes(s, list(loops)):
                self.err(("loops", loop), f"loop name {loop!r} {why} (interfaces.{kind})",
                         key=True)
            for ref, loop in cls.loop_references(s):
                if loop not in loops:
                    self.err(p + tuple(ref), f"unknown loop {loop!r}" + suggest(loop, loops)
                             + (f"; loops: {', '.join(loops)}" if loops else "; no loops"),
                             key=ref[-1] == loop)
            out[kind] = s
        return out

    def file_section(self, key: str, cls, data: dict):
        if data.get(key) is None:
            return None
        s = validate_model(cls, data[key], (key,), self.doc, self.issues)
        if s is not None:
            p = Path(s.path)
            if not p.is_absolute():
                p = Path(self.doc.source_file((key, "path"))).parent / p
            if not p.parent.is_dir():
                self.err((key, "path"), f"directory {str(p.parent)!r} does not exist")
        return s

    # -- scan and tasks ---------------------------------------------------------------------
    def tasks(self, scan: ScanSchema) -> dict[str, tuple[int, int]]:
        """The valid tasks; invalid ones are reported and remembered in ``bad_tasks``."""
        out = {}
        ok = True
        for name, t in scan.tasks.items():
            path = ("scan", "tasks", name)
            if t.divisor is not None and t.period is not None:
                self.err(path + ("period",), "give either divisor or period, not both")
                ok = False
                continue
            divisor = t.divisor or 1
            if t.period is not None:
                ratio = t.period / scan.period
                divisor = round(ratio)
                if divisor < 1 or abs(ratio - divisor) > 1e-9 * max(1.0, ratio):
                    self.err(path + ("period",),
                             f"must be a whole multiple of the scan period {scan.period:g} s "
                             f"(got {t.period:g} s = {ratio:.6g} periods)")
                    ok = False
                    continue
            if t.phase >= divisor:
                self.err(path + ("phase",), f"must be < divisor {divisor} (got {t.phase})")
                ok = False
                continue
            out[name] = (divisor, t.phase)
        self.bad_tasks = set(scan.tasks) - set(out)
        return out

    # -- drivers ----------------------------------------------------------------------------
    def drivers(self, data: Any, scan: ScanSchema | None) -> dict[str, DriverSpec] | None:
        from drivers.registry import known_kinds

        if not isinstance(data, dict) or not data:
            self.err(("drivers",), "must be a mapping of driver names to drivers, with at "
                                   f"least one driver (got {_show(data)})")
            return None
        out: dict[str, DriverSpec] = {}
        failed = False
        owner: dict[str, tuple[str, Path_]] = {}
        for name, body in data.items():
            path = ("drivers", name)
            if not NAME_RE.match(name):
                self.err(path, "driver names start with a letter or '_' and hold only "
                               "letters, digits, '_', '.', '-'", key=True)
            if not isinstance(body, dict):
                self.err(path, f"must be a mapping with a 'kind' (got {_show(body)})")
                failed = True
                continue
            kind = body.get("kind")
            if kind is None:
                self.err(path + ("kind",), "required key is missing (one of "
                                           f"{', '.join(known_kinds())})")
                failed = True
                continue
            kinds = known_kinds()
            if kind not in kinds:
                self.err(path + ("kind",), f"unknown driver kind {kind!r}"
                         + suggest(kind, kinds) + f"; known: {', '.join(kinds)}")
                failed = True
                continue
            spec = self.driver(name, kind, body, scan)
            if spec is None:
                failed = True
                continue
            out[name] = spec
            for direction, names in (("inputs", spec.inputs), ("outputs", spec.outputs)):
                for i, pname in enumerate(names):
                    ppath = self._point_path(name, body, direction, pname)
                    if pname in owner:
                        other, _ = owner[pname]
                        self.err(ppath, f"point name {pname!r} is already used by driver "
                                        f"{other!r}: signal names are unique in the process "
                                        "image")
                        failed = True
                    else:
                        owner[pname] = (name, ppath)
        return None if failed else out

    def _point_path(self, driver: str, body: dict, direction: str, pname: str) -> Path_:
        points = body.get(direction)
        if isinstance(points, list):
            for i, p in enumerate(points):
                if isinstance(p, dict) and p.get("name") == pname:
                    return ("drivers", driver, direction, i, "name")
        # a point the driver derives (sim: a channel's signal): where its name is written
        return ("drivers", driver) + (_where_written(body, pname) or ())

    def driver(self, name: str, kind: str, body: dict, scan: ScanSchema | None):
        """One driver, the same way for every kind: its section validated by the class's
        ``config_schema`` (none: passed unchecked), then a trial driver built by
        :func:`~drivers.registry.create_driver`; its errors placed from their path."""
        from drivers.registry import create_driver, driver_class

        path = ("drivers", name)
        try:
            cls = driver_class(kind)
        except Exception as exc:      # the kind's module cannot be loaded
            self.err(path + ("kind",), str(exc))
            return None
        section = {k: v for k, v in body.items() if k != "kind"}
        if cls.config_schema is not None:
            s = validate_model(cls.config_schema, section, path, self.doc, self.issues)
            if s is None:
                return None
            section = s.model_dump(exclude_unset=True, by_alias=True)
        if scan is None:      # the driver's checks against the scan period wait for a valid scan
            return None
        try:
            drv = create_driver(kind, section, name=name, clock=time.monotonic,
                                context=_driver_context(self.doc, name, scan.period))
        except Exception as exc:       # the driver's own checks: ConfigKeyError, init errors
            for where, msg in _located(exc):
                self.err(path + where, msg, key=msg.startswith("unknown key"))
            return None
        return DriverSpec(name, kind, section, list(drv.inputs), list(drv.outputs),
                          lockstep=section.get("lockstep"), plant=drv.simulated_plant)

    # -- loops ------------------------------------------------------------------------------
    def loops(self, schemas: dict[str, LoopSchema], scan: ScanSchema,
              tasks: dict[str, tuple[int, int]], drivers: dict[str, DriverSpec] | None):
        from runtime.laws import known_kinds, law_class

        kinds = known_kinds()
        inputs: dict[str, str] = {}
        outputs: dict[str, str] = {}
        for d in (drivers or {}).values():
            inputs.update(dict.fromkeys(d.inputs, d.name))
            outputs.update(dict.fromkeys(d.outputs, d.name))
        writers: dict[str, str] = {}
        self.writers = writers          # output point -> "loop 'NAME'" (selectors add theirs)
        specs = {}
        for name, s in schemas.items():
            p = ("loops", name)
            ok = True
            # law and model kind (declared by the law's class)
            cls = None
            if s.law not in kinds:
                self.err(p + ("law",), f"unknown law {s.law!r}" + suggest(s.law, kinds)
                         + f"; known: {', '.join(kinds)}")
                ok = False
            else:
                try:
                    cls = law_class(s.law)
                except (ImportError, ValueError) as exc:
                    self.err(p + ("law",), f"law {s.law!r} cannot be loaded: {exc}")
                    ok = False
            if cls is not None and s.model.kind not in cls.model_kinds:
                need = "/".join(k.upper() for k in cls.model_kinds)
                self.err(p + ("model", "kind"), f"law {s.law} needs an {need} model "
                         f"(kind: {' or '.join(cls.model_kinds)}); got {s.model.kind!r}")
                ok = False
                cls = None      # no tuning or law check on a model it is not designed for
            # task
            if s.task in self.bad_tasks:
                ok = False
                period = scan.period
            elif s.task not in tasks:
                self.err(p + ("task",), f"unknown task {s.task!r}" + suggest(s.task, tasks)
                         + f"; tasks: {', '.join(tasks)}")
                ok = False
                period = scan.period
            else:
                period = tasks[s.task][0] * scan.period
            # signals
            split_limits = self.split(p, s) if s.split is not None else None
            ok &= s.split is None or split_limits is not None
            if drivers is not None:
                ok &= self.signal(p + ("pv",), s.pv, inputs, outputs, want="input")
                for where, out in self.loop_outputs(p, s):
                    ok &= self.signal(where, out, outputs, inputs, want="output")
                    if out in writers and writers[out] != f"loop {name!r}":
                        self.err(where, f"output {out!r} is already written by "
                                        f"{writers[out]}: one writer per signal")
                        ok = False
                    writers.setdefault(out, f"loop {name!r}")
                if s.sp_source is not None:
                    src = s.sp_source
                    if src.startswith("loop:"):
                        other = src[5:]
                        if other == name:
                            self.err(p + ("sp_source",), "a loop cannot be its own cascade "
                                                         "source")
                            ok = False
                        elif other not in schemas and other not in (
                                self.doc.data.get("loops") or {}):
                            self.err(p + ("sp_source",), f"no loop named {other!r}"
                                     + suggest(other, schemas))
                            ok = False
                    else:
                        ok &= self.signal(p + ("sp_source",), src, inputs, outputs,
                                          want="input", hint=" (or loop:NAME for another "
                                                             "loop's output)")
            if drivers is not None and s.track is not None:
                ok &= self.signal(p + ("track", "input"), s.track.input, inputs, outputs,
                                  want="input")
                if s.track.active is not None:
                    ok &= self.signal(p + ("track", "active"), s.track.active, inputs,
                                      outputs, want="input")
            if s.ff is not None:
                if drivers is not None:
                    ok &= self.signal(p + ("ff", "input"), s.ff.input, inputs, outputs,
                                      want="input")
                if s.ff.lead > 0 and s.ff.lag == 0:
                    self.err(p + ("ff", "lead"), "a lead needs a lag > 0 (a pure lead is not "
                                                 "realisable)")
                    ok = False
            if s.ratio is not None:
                ok &= self.ratio(p + ("ratio",), s, inputs, outputs, drivers is not None)
            if s.initial_mode == "cascade" and s.sp_source is None and s.ratio is None:
                self.err(p + ("initial_mode",), "cascade needs sp_source (an input or "
                                                "loop:NAME) or a ratio station")
                ok = False
            ok &= self.limits(p, s, split_limits)
            # tuning and the law itself
            tuning, sources = (self.tuning(p, s, cls, period) if cls is not None
                               else (None, None))
            if tuning is None:
                continue
            model = ProcessModel(s.model.kind, s.model.gain, s.model.tau, s.model.dead_time)
            samples = model.dead_time / period
            if not samples <= MAX_DEAD_TIME_SAMPLES:
                self.err(p + ("model", "dead_time"),
                         f"is {samples:.6g} samples of the loop's period {period:g} s; the law "
                         f"holds the dead time sample by sample, at most "
                         f"{MAX_DEAD_TIME_SAMPLES} (got {model.dead_time:g} s)")
                continue
            if not self.build_law(p, s, cls, model, period, tuning):
                continue
            sched = () if s.schedule is None else self.schedule(
                p + ("schedule",), s, cls, period, inputs, outputs, drivers is not None)
            if ok and sched is not None:
                specs[name] = LoopSpec(name, s, model, tuning, sources, s.task, period, sched)
        self.cascade_cycles(schemas)
        return specs

    def schedule(self, p: Path_, s: LoopSchema, cls, period: float, inputs: dict,
                 outputs: dict, wired: bool) -> tuple | None:
        """A loop's gain schedule (:mod:`runtime.gain_schedule`): the variable (the loop's
        own, or an input), the boundaries (every set but the last, increasing, more than 2 x
        hysteresis apart), each set's model and tuning valid for the loop's law (built once
        here, as the loop's own). The sets as ``(below, model, tuning)``, or ``None``."""
        from runtime.gain_schedule import BLOCK_VARIABLES

        g, ok = s.schedule, True
        if g.variable not in BLOCK_VARIABLES and wired:
            ok &= self.signal(p + ("variable",), g.variable, inputs, outputs, want="input",
                              hint=" (or pv, sp, op: the loop's own)")
        sets, prev, last = [], None, len(g.sets) - 1
        for i, st in enumerate(g.sets):
            q = p + ("sets", i)
            if i < last and st.below is None:
                self.err(q, "needs 'below' (every set but the last holds below a boundary)")
                ok = False
            elif i == last and st.below is not None:
                self.err(q + ("below",), "the last set holds above the last boundary: no "
                                         "'below'")
                ok = False
            elif st.below is not None:
                if prev is not None and not st.below - prev > 2 * g.hysteresis:
                    self.err(q + ("below",), f"must be above the previous boundary {prev:g} "
                                             f"by more than 2 x hysteresis {g.hysteresis:g} "
                                             f"(got {st.below:g})")
                    ok = False
                prev = st.below
            if st.model.kind not in cls.model_kinds:
                need = "/".join(k.upper() for k in cls.model_kinds)
                self.err(q + ("model", "kind"), f"law {s.law} needs an {need} model (kind: "
                         f"{' or '.join(cls.model_kinds)}); got {st.model.kind!r}")
                ok = False
                continue
            ss = s.model_copy(update={"model": st.model, "tuning": st.tuning})
            tuning, _ = self.tuning(q, ss, cls, period)
            if tuning is None:
                ok = False
                continue
            model = ProcessModel(st.model.kind, st.model.gain, st.model.tau, st.model.dead_time)
            if not model.dead_time / period <= MAX_DEAD_TIME_SAMPLES:
                self.err(q + ("model", "dead_time"), f"is {model.dead_time / period:.6g} "
                         f"samples of the loop's period {period:g} s; at most "
                         f"{MAX_DEAD_TIME_SAMPLES}")
                ok = False
                continue
            if not self.build_law(q, ss, cls, model, period, tuning):
                ok = False
                continue
            sets.append((st.below, model, tuning))
        return tuple(sets) if ok else None

    def ratio(self, p: Path_, s: LoopSchema, inputs: dict, outputs: dict, wired: bool) -> bool:
        """A loop's ratio station (:mod:`runtime.ratio`): its wild flow an input, its limits
        ordered with the initial ratio inside, and no other cascade source."""
        r, ok = s.ratio, True
        if wired:
            ok &= self.signal(p + ("input",), r.input, inputs, outputs, want="input")
        lo, hi = r.limits
        if not lo < hi:
            self.err(p + ("limits",), f"must be [low, high] with low < high (got [{lo:g}, "
                                      f"{hi:g}])")
            ok = False
        elif not lo <= r.initial <= hi:
            self.err(p + ("initial",), f"must be inside limits [{lo:g}, {hi:g}] (got "
                                       f"{r.initial:g})")
            ok = False
        if s.sp_source is not None:
            self.err(p, f"a ratio station is the loop's cascade SP source: remove sp_source "
                        f"{s.sp_source!r} (one source)")
            ok = False
        return ok

    def signal(self, path: Path_, sig: str, good: dict, wrong: dict, *, want: str,
               hint: str = "") -> bool:
        if sig in good:
            return True
        if sig in wrong:
            other = "output" if want == "input" else "input"
            self.err(path, f"{sig!r} is an {other} of driver {wrong[sig]!r}; it must be an "
                           f"{want}")
        else:
            self.err(path, f"no driver has an {want} named {sig!r}" + suggest(sig, good)
                     + hint)
        return False

    def loop_outputs(self, p: Path_, s: LoopSchema) -> list[tuple[Path_, str]]:
        """The output points a loop writes, each with the key path where it is named: its
        ``op``, or each ``split`` entry's ``output``; none (and an issue) when it has
        neither or both."""
        if s.split is None:
            if s.op is None and p[-1] in self.members:
                return []           # its selector writes the output (checked there)
            if s.op is None:
                self.err(p, "a loop needs op (its output point) or split (several outputs "
                            "over ranges of its output)", key=True)
                return []
            return [(p + ("op",), s.op)]
        if s.op is not None:
            self.err(p + ("op",), "give op or split, not both (with split the loop output "
                                  "drives the split entries' outputs)")
            return []
        return [(p + ("split", i, "output"), e.output) for i, e in enumerate(s.split)]

    def split(self, p: Path_, s: LoopSchema) -> tuple[float, float] | None:
        """A loop's ``split`` entries (:mod:`runtime.split_range`) checked; the loop's derived
        OP limits, or ``None`` with the issues reported."""
        from runtime.split_range import SplitOutput, live_op_range

        ok = True
        entries = []
        seen: dict[str, int] = {}
        for i, e in enumerate(s.split or ()):
            if e.output in seen:
                self.err(p + ("split", i, "output"), f"output {e.output!r} is already split "
                                                     f"entry {seen[e.output]}")
                ok = False
            seen.setdefault(e.output, i)
            try:
                entries.append(SplitOutput(e.output, e.op_range, e.out_range, e.out_limits))
            except ValueError as exc:
                key = ("out_limits" if "out_limits" in str(exc) else
                       "out_range" if "out_range" in str(exc) else "op_range")
                self.err(p + ("split", i, key), str(exc).split(": ", 1)[-1])
                ok = False
        for key in ("op_low", "op_high"):
            if getattr(s, key) is not None:
                self.err(p + (key,), "not given with split: the loop's OP limits are the "
                                     "split outputs' combined range")
                ok = False
        return live_op_range(tuple(entries)) if ok else None

    def limits(self, p: Path_, s: LoopSchema,
               op_limits: tuple[float, float] | None = None) -> bool:
        ok = True
        inf = math.inf
        op_lo = -inf if s.op_low is None else s.op_low
        op_hi = inf if s.op_high is None else s.op_high
        if op_limits is not None:
            op_lo, op_hi = op_limits
        sp_lo = -inf if s.sp_low is None else s.sp_low
        sp_hi = inf if s.sp_high is None else s.sp_high
        if not op_lo < op_hi:
            self.err(p + ("op_high",), f"must be > op_low {op_lo:g} (got {op_hi:g})")
            ok = False
        if not sp_lo <= sp_hi:
            self.err(p + ("sp_high",), f"must be >= sp_low {sp_lo:g} (got {sp_hi:g})")
            ok = False
        a = s.alarms
        given = [(k, getattr(a, k)) for k in ("pv_low_low", "pv_low", "pv_high", "pv_high_high")
                 if getattr(a, k) is not None]
        for (lo_key, lo), (hi_key, hi) in zip(given, given[1:]):   # LL < L < H < HH
            if not lo < hi:
                self.err(p + ("alarms", hi_key), f"must be > {lo_key} {lo:g} (got {hi:g})")
                ok = False
        if s.bad_pv_action == "safe" and s.safe_output is None:
            self.err(p + ("bad_pv_action",), "'safe' needs safe_output")
            ok = False
        if ok and s.safe_output is not None and not op_lo <= s.safe_output <= op_hi:
            self.err(p + ("safe_output",), f"must be inside [op_low, op_high] = "
                                           f"[{op_lo:g}, {op_hi:g}] (got {s.safe_output:g})")
            ok = False
        if ok and not op_lo <= s.initial_output <= op_hi:
            self.err(p + ("initial_output",), f"must be inside [op_low, op_high] = "
                                              f"[{op_lo:g}, {op_hi:g}] (got "
                                              f"{s.initial_output:g})")
            ok = False
        if ok and not sp_lo <= s.initial_sp <= sp_hi:
            self.err(p + ("initial_sp",), f"must be inside [sp_low, sp_high] = "
                                          f"[{sp_lo:g}, {sp_hi:g}] (got {s.initial_sp:g})")
            ok = False
        return ok

    def tuning(self, p: Path_, s: LoopSchema, cls, period: float
               ) -> tuple[dict | None, dict | None]:
        """The loop's tuning and each value's source; ``auto`` values from the law's rule
        at the loop's sample ``period`` (s; a rule may bound a setting by it)."""
        from runtime.laws import TuningError
        from runtime.tuning import tune, tuning_options

        tp = p + ("tuning",)
        t = s.tuning
        if t == "auto":
            wanted: dict[str, Any] = {}
            auto_all = True
        elif isinstance(t, dict):
            wanted, auto_all = {}, False
            for k, v in t.items():
                if isinstance(v, bool) or not isinstance(v, (int, float, str)):
                    self.err(tp + (k,), f"must be a number, a word or auto (got {_show(v)})")
                    return None, None
                if isinstance(v, (int, float)) and not -_FLOAT_MAX <= v <= _FLOAT_MAX:
                    # NaN, infinities, and integers no float holds
                    self.err(tp + (k,), f"must be finite (got {v})")
                    return None, None
                wanted[k] = v
        else:
            self.err(tp, f"must be 'auto' or a mapping of parameter names to values "
                         f"(got {_show(t)})")
            return None, None
        if not auto_all and not self.tuning_keys(tp, s.law, cls, wanted):
            return None, None
        needs_tuner = auto_all or any(v == "auto" for v in wanted.values())
        params, sources = {}, {}
        if needs_tuner:
            if cls.tuner is None:
                self.err(tp, f"law {s.law} has no tuning rule: give its parameters as numbers")
                return None, None
            op = p + ("tuner_options",)
            allowed = tuning_options(s.law)
            bad = [k for k in s.tuner_options if k not in allowed]
            for k in bad:
                self.err(op + (k,), f"not an option of the {s.law} tuning rule"
                         + suggest(k, allowed) + f"; options: {', '.join(allowed) or 'none'}",
                         key=True)
            if bad:
                return None, None
            model = ProcessModel(s.model.kind, s.model.gain, s.model.tau, s.model.dead_time)
            try:
                result = tune(s.law, model, ts=period, **s.tuner_options)
            except TuningError as exc:
                if exc.path and exc.path[0] in s.tuner_options:
                    self.err(op + exc.path, exc.message)
                else:       # a default the rule cannot use for this model ("tau_c ... given")
                    self.err(op if s.tuner_options else p + ("model",),
                             f"tuning rule for {s.law} refused: {exc}")
                return None, None
            except ValueError as exc:       # the model (kind, dead time)
                self.err(p + ("model",), f"tuning rule for {s.law} refused: {exc}")
                return None, None
            rule = {k: result.sources.get(k, "tuning rule") for k in result.params}
            if auto_all:
                params, sources = dict(result.params), rule
            else:
                for k, v in wanted.items():
                    if v == "auto":
                        if k not in result.params:
                            self.err(tp + (k,), f"the {s.law} tuning rule does not give {k!r} "
                                     f"(it gives {', '.join(result.params)})")
                            return None, None
                        params[k], sources[k] = result.params[k], rule[k]
        elif s.tuner_options:
            self.err(p + ("tuner_options",), "only used with tuning: auto (or a parameter "
                                             "set to auto)")
            return None, None
        for k, v in wanted.items():
            if v != "auto":
                params[k], sources[k] = v, "config"
        return params, sources

    def tuning_keys(self, tp: Path_, law: str, cls, wanted: dict) -> bool:
        """The keys of a tuning mapping against the law's :meth:`tuning_schema`: unknown keys
        at their key (with a suggestion), required keys missing (``auto`` counts as given)."""
        schema = cls.tuning_schema()
        bad = [k for k in wanted if k not in schema.keys]
        for k in bad:
            self.err(tp + (k,), f"not a parameter of law {law}" + suggest(k, schema.keys)
                     + f"; parameters: {', '.join(schema.keys)}", key=True)
        missing = [k for k in schema.required if k not in wanted]
        if missing and not bad:
            self.err(tp, f"missing parameter(s) {', '.join(map(repr, missing))} of law {law} "
                         "(give them or use auto)")
        return not bad and not missing

    def build_law(self, p: Path_, s: LoopSchema, cls, model, period, tuning) -> bool:
        """Construct the law once at the loop's period: a :class:`TuningError` is placed at
        its key; any other refusal is the model's (the period and the keys are checked)."""
        from runtime.laws import TuningError

        tp = p + ("tuning",)
        try:
            cls(model, period, **tuning)
        except TuningError as exc:
            self.err(tp + exc.path, exc.message)
            return False
        except ValueError as exc:
            self.err(p + ("model",), f"law {s.law} refused the model: {exc}")
            return False
        except TypeError as exc:        # a law whose tuning_schema() does not match its keywords
            self.err(tp, f"law {s.law} refused the tuning: {exc}")
            return False
        return True

    def cascade_cycles(self, schemas: dict[str, LoopSchema]) -> None:
        reported: set[str] = set()
        for start in schemas:
            seen = [start]
            cur = start
            while True:
                s = schemas.get(cur)
                src = s.sp_source if s else None
                if not src or not src.startswith("loop:"):
                    break
                cur = src[5:]
                if cur == start:
                    if not reported & set(seen):
                        self.err(("loops", start, "sp_source"), "cascade cycle: "
                                 + " -> ".join(seen + [start]))
                    reported.update(seen)
                    break
                if cur in seen:
                    break
                seen.append(cur)


def validate_document(doc: Document) -> Config:
    """Validate a loaded document; :class:`ConfigError` with every issue found."""
    v = _Validator(doc)
    cfg = v.run()
    if v.issues or cfg is None:
        raise ConfigError(v.issues or [Issue((), "invalid configuration", doc.mark(()))])
    return cfg


def load_config(path: str | Path, overrides=()) -> Config:
    """Load and validate the configuration file ``path`` (and its includes), with the
    command-line ``overrides`` (``["drivers.plc.port=5021"]``,
    :func:`~runtime.config.loader.apply_overrides`) applied first."""
    doc = load_yaml(path)
    if overrides:
        apply_overrides(doc, overrides)
    return validate_document(doc)

