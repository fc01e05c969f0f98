"""Online change: the difference between the configuration that runs and an edited one, and
its application at one scan boundary.

:func:`diff` compares two validated :class:`~runtime.config.validate.Config` (pure: no I/O)
and returns a list of :class:`Change`: the key path (``loops.tic1.op_high``), the old and the
new value, and whether it may change online. A whole entity added or removed (a loop, a
driver, a point, a task, the ``trend`` section) is one change at its path.

**What may change online is an explicit table**, :data:`ONLINE`: a path pattern (``*`` is any
one name; a pattern matches every path below it) -> the action that applies it. Anything not
in the table needs a restart, with the reason of :data:`OFFLINE` (or a generic one): that is
the safe default for a setting added later. To make a new setting online-changeable, add one
line to :data:`ONLINE` (and, if its action is new, its step in :meth:`Plan.apply`).

:class:`Reloader` is what ``smcrt reload``/``diff``/``apply`` and SIGHUP talk to: it loads and
validates the file in the caller's thread (never the scan thread), diffs it, prepares a
:class:`Plan` (new :class:`~runtime.block.LoopConfig` objects, the new laws built, the new
point definitions) and submits the plan as ONE :class:`~runtime.scan.Command` (``reload``):
one scan applies all of it or, when any part is refused, none of it. Each applied change is
logged with its source and before -> after (one line per change) and appended to the command
log. After applying, ``rt.config`` is the new configuration and every changed loop's
``configured_law`` (the retained ``configured`` fingerprint) is the law applied. After a
``partial`` reload, ``rt.config`` is the file reloaded although its changes that need a
restart are not in force: :attr:`Reloader.restart_pending` lists them.

Crash consistency: ``reload`` applies a file already on disk, so a restart after a kill at
any moment runs that file, wholly; the retained state's fingerprint tells a warm start
whether the law it saved came from this file (kept) or not (the file wins). ``apply``
replaces the file atomically (``os.replace``) before reloading it, so the file is wholly the
old or wholly the new one.
"""

from __future__ import annotations

import logging
import os
import shutil
import threading
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from fnmatch import fnmatchcase
from pathlib import Path
from typing import Any

log = logging.getLogger("runtime.online")

__all__ = ["Change", "ONLINE", "OFFLINE", "Plan", "Reloader", "classify", "diff", "settings"]


class _Missing:
    def __repr__(self) -> str:
        return "<absent>"


MISSING: Any = _Missing()
"""The value of a setting on the side where it does not exist (an added or removed entity)."""

# --------------------------------------------------------------------------- the table
ONLINE: dict[str, str] = {
    # pattern -> action (see Plan.apply); ``*`` is one name; a pattern covers what is below it
    "description": "none",
    "sim": "none",                                  # read by `smcrt sim` only
    "loops.*.model": "law",                         # bumpless, as the `model` command
    "loops.*.tuning": "law",
    "loops.*.tuner_options": "none",                # feeds `tuning: auto`: its result is diffed
    "loops.*.op_low": "loop", "loops.*.op_high": "loop", "loops.*.op_rate": "loop",
    "loops.*.sp_low": "loop", "loops.*.sp_high": "loop", "loops.*.sp_ramp": "loop",
    "loops.*.pv_filter": "loop", "loops.*.gap": "loop", "loops.*.description": "loop",
    "loops.*.bad_pv_action": "loop", "loops.*.safe_output": "loop",
    "loops.*.auto_return": "loop", "loops.*.bad_pv_delay": "loop",
    "loops.*.alarms": "loop",
    # the loop functions' settings (runtime/function_change.py: bumpless; inputs stay wired)
    "loops.*.ff.gain": "function", "loops.*.ff.lead": "function",
    "loops.*.ff.lag": "function", "loops.*.ff.dead_time": "function",
    "loops.*.ratio.limits": "function", "loops.*.ratio.bias": "function",
    "loops.*.ratio.initial": "function",           # the next cold start's ratio
    "loops.*.schedule.sets": "function", "loops.*.schedule.hysteresis": "function",
    "loops.*.sp_track_pv_in_manual": "loop",
    "loops.*.startup_grace": "loop",                # used at the next start
    "loops.*.initial_mode": "loop", "loops.*.initial_sp": "loop",
    "loops.*.initial_output": "loop",               # cold-start values: the next cold start
    "drivers.*.inputs.*.scaling": "point", "drivers.*.inputs.*.unit": "point",
    "drivers.*.inputs.*.max_age": "point",
    "drivers.*.outputs.*.scaling": "point", "drivers.*.outputs.*.unit": "point",
    "drivers.*.outputs.*.safe_value": "point", "drivers.*.outputs.*.on_stop": "point",
    "trend.max_bytes": "trend", "trend.backups": "trend", "trend.flush_every": "trend",
    "retain.period": "retain", "retain.min_interval": "retain",
    "retain.op_interval": "retain", "retain.backup": "retain", "retain.fsync": "retain",
    "retain.cold_start": "none",                    # read at start only
    # interface settings that change without a new process (each interface's reconfigure)
    "interfaces.modbus_view.allow": "interface", "interfaces.modbus_view.writable": "interface",
    "interfaces.modbus_view.accept_unit_ff": "interface",
    "interfaces.modbus_view.write_timeout": "interface",
    "interfaces.modbus_view.idle_timeout": "interface",
    "interfaces.modbus_view.max_connections": "interface",
    "interfaces.opcua.write_timeout": "interface",
    "interfaces.web.write_timeout": "interface",
    "interfaces.web.update_interval": "interface",
    "interfaces.web.allow_anonymous": "interface",
}
"""What may change online: a path pattern -> how :meth:`Plan.apply` applies it."""

OFFLINE: dict[str, str] = {
    # pattern -> why a change there needs a restart (first match wins; more specific first)
    "loops.*.law": "a different law kind: its state cannot be carried over",
    "loops.*.pv": "rewiring a loop's signals changes the scan plan",
    "loops.*.op": "rewiring a loop's signals changes the scan plan",
    "loops.*.sp_source": "rewiring a loop's signals changes the scan plan",
    "loops.*.ff.input": "the feedforward's disturbance input is wired into the scan plan "
                        "when the loop is built",
    "loops.*.ff": "a feedforward added or removed changes the loop's wiring (its input)",
    "loops.*.ratio.input": "the wild flow is wired into the scan plan when the loop is built",
    "loops.*.ratio": "a ratio station added or removed changes the loop's SP source",
    "loops.*.schedule.variable": "the scheduling variable is wired into the scan plan when "
                                 "the loop is built",
    "loops.*.schedule": "a gain schedule added or removed changes how the loop's law is chosen",
    "loops.*.split": "the split outputs are wired into the scan plan and their safe values set "
                     "when the loop is built",
    "selectors": "a selector's loops and output are wired into the scan plan when it is built",
    "heartbeat": "a heartbeat point is an output of the scan plan, wired when it is built",
    "alarm_journal": "the alarm journal's file is opened when the runtime starts",
    "loops.*.task": "the loop's task sets its period, the law's sample time",
    "scan.period": "the base period is every law's sample time and every task's clock",
    "scan.tasks": "a task period changes the laws' sample time",
    "scan.realtime": "real-time options are applied once, when the process starts",
    "scan": "the executive takes its scan settings when it is built",
    "trend.path": "a new trend file is opened when the runtime starts",
    "retain.path": "a new retained-state file is read when the runtime starts",
    "interfaces": "the operator interfaces take their settings when they start",
}
"""Reasons for the paths outside :data:`ONLINE` (a path matching neither gets a generic one)."""

_ENTITY = {
    # path pattern of an entity -> its name in "added"/"removed" reasons
    "loops.*": ("loop", "a new loop block and its wiring are made when the runtime starts",
                "a loop removed leaves its output to be set safe and unwired at a restart"),
    "drivers.*": ("driver", "a new driver needs the driver opened",
                  "a driver removed must be closed with its outputs set safe"),
    "drivers.*.inputs.*": ("point", "a driver's point map is set when it is opened", None),
    "drivers.*.outputs.*": ("point", "a driver's point map is set when it is opened", None),
    "scan.tasks.*": ("task", "tasks are scheduled when the executive is built", None),
    "trend": ("trend section", "the trend file is opened when the runtime starts", None),
    "retain": ("retain section", "the retained state is read when the runtime starts", None),
}


def _match(pattern: str, path: tuple) -> bool:
    parts = pattern.split(".")
    return len(path) >= len(parts) and all(fnmatchcase(str(p), q) for p, q in zip(path, parts))


def _exact(pattern: str, path: tuple) -> bool:
    return len(pattern.split(".")) == len(path) and _match(pattern, path)


def classify(path: tuple, old: Any = None, new: Any = None) -> tuple[bool, str]:
    """``(online, action or reason)`` of a change at ``path`` (a tuple of keys): the action of
    the first :data:`ONLINE` pattern that matches, else ``False`` and why a restart is needed.
    ``old``/``new`` :data:`MISSING` mark an added/removed entity."""
    if old is MISSING or new is MISSING:
        for pattern, (what, added, removed) in _ENTITY.items():
            if _exact(pattern, path):
                if old is MISSING:
                    return False, f"{what} added: {added}: restart"
                return False, f"{what} removed: {removed or added}: restart"
    for pattern, action in ONLINE.items():
        if _match(pattern, path):
            return True, action
    for pattern, reason in OFFLINE.items():
        if _match(pattern, path):
            return False, f"{reason}: restart"
    if path and path[0] == "drivers":
        return False, ("a driver's link, addresses and point map are set when it is opened: "
                       "restart")
    return False, ("not in the table of online changes (runtime/online_change.py ONLINE): "
                   "restart")


# -------------------------------------------------------------------------------- diff
@dataclass(frozen=True)
class Change:
    """One setting that differs: ``path`` (keys), ``old``/``new`` (:data:`MISSING` for an
    entity added or removed), ``online`` and, for an online change, ``action`` (how it is
    applied), else ``reason`` (why it needs a restart)."""

    path: tuple
    old: Any
    new: Any
    online: bool
    action: str = ""
    reason: str = ""

    @property
    def dotted(self) -> str:
        return ".".join(str(p) for p in self.path)

    def to_dict(self) -> dict:
        def show(v):
            return None if v is MISSING else v
        d = {"path": self.dotted, "old": show(self.old), "new": show(self.new),
             "online": self.online}
        if self.old is MISSING:
            d["added"] = True
        if self.new is MISSING:
            d["removed"] = True
        d["action" if self.online else "reason"] = self.action if self.online else self.reason
        return d

    def line(self) -> str:
        """``path: old -> new`` (values cut to 80 characters)."""
        def short(v):
            r = "absent" if v is MISSING else repr(v)
            return r if len(r) <= 80 else r[:77] + "..."
        return f"{self.dotted}: {short(self.old)} -> {short(self.new)}"


def _dump(v: Any) -> Any:
    return v.model_dump() if hasattr(v, "model_dump") else v


def settings(cfg) -> dict:
    """The settings of ``cfg`` (a validated Config) as plain nested data, as the runtime uses
    them: a loop's ``tuning`` is the resolved one (``auto`` computed), its ``model`` the
    validated model; a driver is its kind and its validated section."""
    s = cfg.schema
    loops = {}
    for name, spec in cfg.loops.items():
        d = spec.schema.model_dump()
        d["model"] = spec.model.to_dict()
        d["tuning"] = dict(spec.tuning)
        if spec.schedule and d.get("schedule"):     # the sets' resolved models and tunings
            for st, (_, model, tuning) in zip(d["schedule"]["sets"], spec.schedule):
                st["model"], st["tuning"] = model.to_dict(), dict(tuning)
        loops[name] = d
    out = {"description": s.description, "scan": s.scan.model_dump(),
           "drivers": {n: {"kind": d.kind, **d.section} for n, d in cfg.drivers.items()},
           "loops": loops}
    for key in ("retain", "trend", "sim", "alarm_journal"):
        v = getattr(s, key)
        if v is not None:
            out[key] = v.model_dump()
    for key in ("selectors", "heartbeat"):          # name -> section
        v = getattr(s, key)
        if v:
            out[key] = {n: _dump(x) for n, x in v.items()}
    if s.interfaces:
        out["interfaces"] = {k: _dump(v) for k, v in s.interfaces.items()}
    return out


def _named(v: Any) -> Any:
    """A list of mappings that all have a ``name`` (driver points) as a mapping by name."""
    if isinstance(v, list) and v and all(isinstance(x, Mapping) and "name" in x for x in v):
        names = [x["name"] for x in v]
        if len(set(names)) == len(names):
            return {x["name"]: dict(x) for x in v}
    return v


def _compare(path: tuple, a: Any, b: Any, out: list[Change]) -> None:
    a, b = _named(a), _named(b)
    if isinstance(a, Mapping) and isinstance(b, Mapping):
        for k in list(a) + [k for k in b if k not in a]:
            _compare(path + (k,), a.get(k, MISSING), b.get(k, MISSING), out)
        return
    if a == b and isinstance(a, bool) == isinstance(b, bool):
        return
    online, what = classify(path, a, b)
    out.append(Change(path, a, b, online, what if online else "", "" if online else what))


def diff(old, new) -> list[Change]:
    """The changes from the validated config ``old`` to ``new``, in document order."""
    out: list[Change] = []
    _compare((), settings(old), settings(new), out)
    return out


# -------------------------------------------------------------------------------- plan
@dataclass
class Plan:
    """The online part of one reload, prepared outside the scan, applied by one scan.

    ``loops``: loop -> new :class:`~runtime.block.LoopConfig`; ``laws``: loop -> (LawSpec,
    the law built at the loop's period); ``points``: (driver, ``inputs``/``outputs``, point
    name, new point); ``trend``/``retain``/``store``: attribute -> value."""

    rt: Any
    config: Any
    changes: list[Change]
    loops: dict = field(default_factory=dict)
    laws: dict = field(default_factory=dict)
    points: list = field(default_factory=list)
    trend: dict = field(default_factory=dict)
    retain: dict = field(default_factory=dict)
    store: dict = field(default_factory=dict)
    interfaces: dict = field(default_factory=dict)   # kind -> new section (after the scan)
    functions: dict = field(default_factory=dict)    # loop -> runtime.function_change change
    notes: list = field(default_factory=list)
    t: float | None = None              # scan time (s) of the scan that applied it

    def __post_init__(self) -> None:
        self.path = str(self.config.path)

    def __repr__(self) -> str:
        n = sum(c.online for c in self.changes)
        return f"<{n} online change(s) from {self.path}>"

    def apply(self, ex, source: str) -> tuple[bool, str]:
        """Apply every prepared change (scan thread, at the start of a scan). Nothing here
        can be refused: what could fail was built by :func:`prepare`."""
        from runtime import function_change
        t = self.t = ex.k * ex.period_ns / 1e9
        blocks = self.rt.blocks
        notes = []
        for name, cfg in self.loops.items():
            notes += blocks[name].reconfigure(cfg)
        for name, (spec, law) in self.laws.items():
            b = blocks[name]
            held = function_change.scheduled_set_in_service(b)
            if held:
                notes.append(held)
            else:
                b.install_law(spec, law)
            b.configured_law = spec         # the retained fingerprint follows the file
        for name, fc in self.functions.items():
            notes += fc.apply(blocks[name], t)
        for drv, table, pname, point in self.points:
            getattr(drv, table)[pname] = point
        rec = self.rt.trend.recorder if self.rt.trend is not None else None
        for k, v in self.trend.items():
            setattr(rec, k, v)
        if "flush_every_s" in self.trend:
            rec._next_flush_t = -float("inf") if rec.flush_every_s is not None else float("inf")
        for k, v in self.retain.items():
            setattr(self.rt.retain, k, v)
        for k, v in self.store.items():
            setattr(self.rt.retain.store, k, v)
        self.rt.config = self.config
        for c in self.changes:
            if c.online:
                ex.command_log.append({"t": t, "source": source, "loop": _loop_of(c),
                                       "action": "config", "value": c.to_dict(), "ok": True,
                                       "message": c.line()})
                log.info("t=%.3f reload from %s: %s", t, source, c.line())
        for n in notes:
            log.warning("t=%.3f reload from %s: %s", t, source, n)
        self.notes = notes
        # the command log keeps this plan: let go of the runtime, the config and the laws
        self.rt = self.config = None
        self.loops, self.laws, self.points, self.functions = {}, {}, [], {}
        n = sum(c.online for c in self.changes)
        return True, f"{n} change(s) applied" + (f"; {'; '.join(notes)}" if notes else "")


def _loop_of(c: Change) -> str | None:
    return c.path[1] if len(c.path) > 1 and c.path[0] == "loops" else None


def prepare(rt, new, changes: list[Change]) -> Plan:
    """The :class:`Plan` of the online ``changes`` from ``rt``'s config to ``new``.
    ``ValueError``/``TypeError`` (with the loop or point named) when a part cannot be built."""
    from drivers.registry import create_driver
    from runtime import function_change
    from runtime.block import LawSpec
    from runtime.config.build import _default_safe_values, _loop_config, _point_facts
    from runtime.split_range import point_safe_values

    plan = Plan(rt, new, changes)
    online = [c for c in changes if c.online]
    actions = {}
    for c in online:
        actions.setdefault(c.action, []).append(c)
    # trial drivers (never opened) of the drivers whose points change: the new definitions
    safe = {}                    # output -> the safe_output of the loop that runs on it
    for b in rt.executive.loops:
        spec = new.loops.get(b.block.name)
        value = spec.schema.safe_output if spec is not None else b.block.config.safe_output
        safe.update(point_safe_values(b.op, b.block.config.split, value))
    for sel in rt.executive.selectors.values():       # selectors change only by a restart
        safe.update(point_safe_values(sel.config.output, (), sel.config.safe_output))
    trial = {}
    for c in actions.get("point", []):
        dname = c.path[1]
        running, spec = rt.drivers.get(dname), new.drivers.get(dname)
        if running is None or spec is None or running.kind != spec.kind:
            raise ValueError(f"point {c.path[3]}: driver {dname} does not run as kind "
                             f"{spec.kind if spec else '?'}: restart")
        if dname not in trial:
            drv = create_driver(spec.kind, spec.section, name=dname, clock=lambda: 0.0,
                                context=new.driver_context(dname))
            _default_safe_values(drv, safe)
            trial[dname] = drv
            for table in ("inputs", "outputs"):
                for pname, point in getattr(drv, table).items():
                    if getattr(running, table).get(pname) not in (None, point):
                        plan.points.append((running, table, pname, point))
    # a loop's safe_output is its output point's safe value when the point has none of its own
    swapped = {(d.name, n) for d, _, n, _ in plan.points}
    for dname, running in rt.drivers.items():
        if dname in trial or dname not in new.drivers:
            continue
        given = {p.get("name"): p.get("safe_value")
                 for p in new.drivers[dname].section.get("outputs") or () if isinstance(p, dict)}
        for pname, cur in running.outputs.items():
            value = given.get(pname)
            value = safe.get(pname) if value is None else value
            if cur.safe_value != value and (dname, pname) not in swapped:
                plan.points.append((running, "outputs", pname, replace(cur, safe_value=value)))
    loop_names = {c.path[1] for c in actions.get("loop", []) + actions.get("law", [])
                  + actions.get("function", [])}
    drivers = {**rt.drivers, **trial}
    for name, block in rt.blocks.items():
        if name not in new.loops or not (loop_names or trial):
            continue
        spec = new.loops[name]
        old_spec = rt.config.loops.get(name, spec)    # absent after a --partial removal
        cfg = _loop_config(spec, drivers)
        # under --partial a rewired loop keeps its old wiring: the units of its old points
        facts = _point_facts(drivers, old_spec.schema.pv, old_spec.schema.op)
        cfg = replace(cfg, pv_unit=facts.get("pv_unit", ""), op_unit=facts.get("op_unit", ""),
                      pv_range=facts.get("pv_range"))
        cfg = function_change.keep_wiring(block.config, cfg)   # and its functions' wiring
        if cfg != block.config:
            plan.loops[name] = cfg
            fc = function_change.prepare(block, cfg)
            if fc is not None:
                plan.functions[name] = fc
        if any(c.action == "law" and c.path[1] == name for c in online):
            law_spec = LawSpec(block.law_spec.kind, spec.model, dict(spec.tuning))
            try:
                plan.laws[name] = (law_spec, law_spec.build(block.period))
            except (TypeError, ValueError, ArithmeticError) as exc:
                raise ValueError(f"loop {name}: the law refuses the new model/tuning: {exc}") \
                    from None
    tr = new.schema.trend
    if actions.get("trend") and rt.trend is not None and tr is not None:
        plan.trend = {"max_bytes": tr.max_bytes, "backups": tr.backups,
                      "flush_every_s": tr.flush_every}
    for c in actions.get("interface", []):
        kind = c.path[1]
        if getattr(rt, "interfaces", None) is None:
            raise ValueError(f"interfaces.{kind}: no interfaces run in this process: restart")
        plan.interfaces[kind] = (new.schema.interfaces or {})[kind]
    rs = new.schema.retain
    if actions.get("retain") and rt.retain is not None and rs is not None:
        plan.retain = {"period": rs.period, "min_interval": rs.min_interval_s,
                       "op_interval": rs.op_interval}
        plan.store = {"backup": rs.backup, "fsync": rs.fsync}
    return plan


# ----------------------------------------------------------------------------- reloader
class Reloader:
    """Reloads of one running :class:`~runtime.config.build.Runtime` (one at a time).

    ``overrides``: the ``--set`` overrides ``smcrt run`` was started with, applied to every
    file reloaded (so a port given on the command line is not seen as a change).
    ``timeout``: seconds to wait for a scan to take the reload command."""

    def __init__(self, rt, overrides=(), timeout: float = 5.0):
        self.rt = rt
        self.started = str(rt.config.path)      # SIGHUP, `reload` without a file, `apply`
        self.overrides = tuple(overrides or ())
        self.timeout = timeout
        self._lock = threading.Lock()
        self.restart_pending: list[Change] = []

    @property
    def path(self) -> str:
        """The file the runtime was started with (what a restart runs)."""
        return self.started

    def reload(self, path: str | os.PathLike | None = None, *, partial: bool = False,
               dry_run: bool = False, source: str = "api") -> dict:
        """Load ``path`` (default: the running config's file), diff it and, unless
        ``dry_run``, apply its online changes at one scan boundary; the answer (plain data):
        ``ok``, ``applied``, ``config``, ``changes`` (every change), ``restart`` (those that
        need a restart), ``issues`` (validation errors as ``smcrt validate`` prints them),
        ``message``, ``restart_pending`` (offline changes left by earlier ``partial``
        reloads)."""
        with self._lock:
            ans = self._reload(str(path) if path else self.path, partial, dry_run, source)
        ans["restart_pending"] = [c.to_dict() for c in self.restart_pending]
        level = logging.INFO if ans["ok"] else logging.WARNING
        if not dry_run:
            log.log(level, "reload of %s from %s: %s", ans["config"], source, ans["message"])
            for issue in ans["issues"]:
                log.warning("reload of %s from %s: %s", ans["config"], source, issue)
            for c in ans.get("restart", []) if not ans["ok"] else []:
                log.warning("reload of %s from %s refused: %s: %s", ans["config"], source,
                            c["path"], c["reason"])
        return ans

    def _reload(self, path: str, partial: bool, dry_run: bool, source: str) -> dict:
        from runtime.config.loader import ConfigError
        from runtime.config.validate import load_config
        from runtime.scan import Command

        ans: dict = {"ok": False, "applied": False, "config": path, "changes": [],
                     "restart": [], "issues": []}
        try:
            new = load_config(path, self.overrides)
        except ConfigError as exc:
            ans["issues"] = [str(i) for i in exc.issues]
            ans["message"] = (f"{len(exc.issues)} validation error(s): nothing changed")
            return ans
        except OSError as exc:
            ans["message"] = f"cannot read {path}: {exc}: nothing changed"
            return ans
        changes = diff(self.rt.config, new)
        offline = [c for c in changes if not c.online]
        ans["changes"] = [c.to_dict() for c in changes]
        ans["restart"] = [c.to_dict() for c in offline]
        try:
            plan = prepare(self.rt, new, changes)
        except (TypeError, ValueError, ArithmeticError) as exc:
            ans["message"] = f"refused: {exc}: nothing changed"
            return ans
        n_on = len(changes) - len(offline)
        if offline and not partial:
            ans["message"] = (f"refused: {len(offline)} change(s) need a restart (listed in "
                              f"'restart'); nothing changed (--partial applies the "
                              f"{n_on} online change(s))")
            return ans
        if dry_run:
            ans["ok"] = True
            ans["message"] = (f"dry run: {n_on} change(s) would apply online"
                              + (f", {len(offline)} need a restart" if offline else ""))
            return ans
        if not changes:
            ans["ok"] = True
            ans["message"] = "no change"
            return ans
        cmd = self.rt.executive.submit(Command(None, "reload", plan, source=source))
        if not cmd.done.wait(self.timeout):
            if cmd.cancel(f"no scan took it within {self.timeout:g} s"):
                ans["message"] = (f"no scan took the reload within {self.timeout:g} s (is the "
                                  f"runtime running?): nothing changed")
                return ans
            cmd.done.wait(self.timeout)
        ans["ok"] = ans["applied"] = bool(cmd.ok)
        ans["scan_time"] = plan.t
        if cmd.ok:                    # the interfaces' part, after the scan took the rest
            for kind, section in plan.interfaces.items():
                ok, msg = self.rt.interfaces.reconfigure(kind, section)
                (log.info if ok else log.error)("reload from %s: interface %s", source, msg)
                cmd.message += f"; interface {msg}"
                if not ok:
                    ans["ok"] = False
        ans["message"] = cmd.message + (f"; {len(offline)} change(s) need a restart and were "
                                        f"not applied" if offline else "")
        if cmd.ok and Path(path).resolve() != Path(self.started).resolve():
            ans["message"] += (f"; note: a restart runs {self.started}, not {path}: copy it "
                               f"there (or use smcrt apply) to keep it")
        if cmd.ok:
            known = {c.dotted for c in self.restart_pending}
            self.restart_pending += [c for c in offline if c.dotted not in known]
        return ans

    # -- apply ------------------------------------------------------------------------------
    def apply(self, proposal: str | os.PathLike, *, source: str = "api",
              dry_run: bool = False) -> dict:
        """Put ``proposal`` in service: a whole configuration (``smcrt bumptest``'s proposal)
        or a fragment ``{loops: {NAME: {key: value, ...}}}`` for one loop (each key replaces
        the loop's key whole). The merged text is written over the running config file
        (:func:`runtime.commission.proposal.write_over`: validated beside it first, numbered
        backup, atomic replace) and reloaded; a refused reload restores the previous file.
        Only online changes are accepted (nothing is written otherwise). ``dry_run``: the
        same answer up to the write (the review: which keys change, online or not, or why it
        is refused), nothing written or applied."""
        with self._lock:
            ans = self._apply(str(proposal), source, dry_run)
        ans["restart_pending"] = [c.to_dict() for c in self.restart_pending]
        if not dry_run:
            (log.info if ans["ok"] else log.warning)("apply of %s from %s: %s", proposal,
                                                     source, ans["message"])
        return ans

    def _apply(self, proposal: str, source: str, dry_run: bool = False) -> dict:
        import yaml

        from runtime.commission.proposal import Proposal, ProposalError, edit_loop, write_over
        from runtime.config.loader import ConfigError
        from runtime.config.validate import load_config

        target = self.path
        ans: dict = {"ok": False, "applied": False, "config": target, "proposal": proposal,
                     "changes": [], "restart": [], "issues": []}
        try:
            text = Path(proposal).read_text(encoding="utf-8")
            data = yaml.safe_load(text)
        except (OSError, yaml.YAMLError) as exc:
            ans["message"] = f"cannot read {proposal}: {exc}"
            return ans
        original = Path(target).read_text(encoding="utf-8")
        if isinstance(data, dict) and "scan" in data:
            merged = text                                # a whole configuration
        elif isinstance(data, dict) and set(data) == {"loops"} and isinstance(data["loops"], dict) \
                and len(data["loops"]) == 1:
            (loop, keys), = data["loops"].items()
            if not isinstance(keys, dict) or not keys:
                ans["message"] = f"{proposal}: loops.{loop} must be a mapping of settings"
                return ans
            bad = [(k, classify(("loops", loop, k))[1]) for k in keys
                   if not classify(("loops", loop, k))[0] and not _online_below(k)]
            if loop not in self.rt.blocks:
                bad.insert(0, (loop, "not a running loop: adding a loop needs a restart"))
            if bad:
                ans["restart"] = [{"path": f"loops.{loop}.{k}" if k != loop else f"loops.{k}",
                                   "reason": r} for k, r in bad]
                ans["message"] = ("refused: a fragment may change one running loop's online "
                                  "settings only: " + "; ".join(f"{k}: {r}" for k, r in bad))
                return ans
            try:
                merged = edit_loop(original, target, loop, keys)
            except ProposalError as exc:
                ans["message"] = f"refused: {exc}"
                return ans
        else:
            ans["message"] = (f"{proposal}: neither a whole configuration (with 'scan') nor a "
                              f"fragment for one loop ({{loops: {{NAME: {{...}}}}}})")
            return ans
        # the merged text, validated beside the running file, must change only online settings
        tmp = Path(target).with_name(f".{Path(target).name}.apply.tmp")
        try:
            tmp.write_text(merged, encoding="utf-8")
            new = load_config(tmp, self.overrides)
        except ConfigError as exc:
            ans["issues"] = [str(i).replace(str(tmp), proposal) for i in exc.issues]
            ans["message"] = f"{len(exc.issues)} validation error(s): nothing changed"
            return ans
        finally:
            if tmp.exists():
                tmp.unlink()
        changes = diff(self.rt.config, new)
        offline = [c for c in changes if not c.online]
        ans["changes"] = [c.to_dict() for c in changes]
        ans["restart"] = [c.to_dict() for c in offline]
        if offline:
            ans["message"] = (f"refused: {len(offline)} change(s) need a restart (listed in "
                              f"'restart'); the file was not written")
            return ans
        if not changes:
            ans["ok"] = True
            ans["message"] = "no change: the proposal is what runs"
            return ans
        if dry_run:
            ans["ok"] = True
            ans["message"] = f"dry run: {len(changes)} change(s) would apply online"
            return ans
        try:
            bak = write_over(Proposal(target, original, merged, ""), target)
        except ConfigError as exc:           # validated above; the file changed since?
            ans["issues"] = [str(i) for i in exc.issues]
            ans["message"] = "validation error(s): nothing changed"
            return ans
        ans["backup"] = str(bak)
        res = self._reload(target, False, False, source)
        ans.update({k: res[k] for k in ("ok", "applied", "changes", "restart", "issues",
                                        "scan_time") if k in res})
        if res["ok"]:
            ans["message"] = f"{res['message']}; {target} written (previous in {bak})"
            return ans
        _restore(bak, target)
        ans["message"] = f"{res['message']}; {target} restored from {bak}"
        return ans


def _online_below(key: str) -> bool:
    """A loop's ``key`` has online parts (``ff``: its gain and filter, not its input): a
    fragment's change of it is judged by the diff of the merged file."""
    return any(p.startswith(f"loops.*.{key}.") for p in ONLINE)


def _restore(backup: Path, target: str) -> None:
    """Put ``backup`` back over ``target`` atomically (the backup stays)."""
    t = Path(target)
    tmp = t.with_name(f".{t.name}.restore.tmp")
    shutil.copy2(backup, tmp)
    os.replace(tmp, t)
