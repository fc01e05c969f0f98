"""The fault catalogue: every abnormal situation of a link or a transmitter, driven in SIL over
the real drivers, each checked against what the runtime must do (``smcrt faults CATALOGUE``).

A catalogue file (YAML, ``config/examples/fault-catalogue.faults.yaml``)::

    description: ...
    runtime_config: fault-catalogue.yaml        # the runtime's configuration
    plants:                                     # the simulator SPEC of each transport
      modbus: fault-catalogue.modbus.plant.yaml
      can: fault-catalogue.can.plant.yaml
    settle: 10            # s of normal control before the first fault
    gap: 5                # s from a fault's end to the next fault (its recovery window)
    undisturbed: {TIC1: 1.0, FIC2: 1.0}   # |SP - PV| (PV units) every loop keeps when no
                                          # fault is aimed at it
    faults:
      - name: server killed
        event: {transport: modbus, fault: server_down, duration: 2}   # a scenario event, no 'at'
        expect:
          loop: TIC1                     # the loop the fault is aimed at
          quality: [bad]                 # the PV qualities other than good it shows ([]: none)
          reason: [comms_lost]           # the reasons it may give while not good
          action: hold                   # the fallback latched: hold, safe, manual or none
          alarms: [comms:plc, bad_pv, fallback]   # exactly the alarms raised
          recovery: 4                    # s from the fault's end to normal control, at most

The runner serves each SPEC's plant in this process (Modbus TCP on an ephemeral port of
127.0.0.1, the CAN node on a python-can ``virtual`` bus of its own), schedules the faults one
after the other on the devices' clocks (fault *i* at ``settle + sum(duration + gap)`` of those
before it), runs the runtime of ``runtime_config`` in real time with its real drivers, and records
every scan. Per fault it reports and checks, over its *slot* (from its start to the next fault's):

* **detected**: s from the fault's start to the first scan whose PV is not good;
* the **qualities** and **reasons** the PV showed, the **action** (the fallback latched) and
  whether the output was held constant while the PV was not good (``hold``);
* the **alarms** raised (loop alarms of the loop and runtime alarms, with their priority);
* **recovery**: s from the fault's end to the first scan after which the loop is in normal
  control (PV good, no fallback, no active alarm of the loop, no active runtime alarm);
* **others**: every other loop stayed good, in its mode, without a fallback or an alarm, within
  its ``undisturbed`` band; and the scan had no overrun.

Times are scan times (s), the fault instants those at which the device's clock passed them.
:class:`~runtime.config.loader.ConfigError` (file:line) for a catalogue that does not parse.
"""

from __future__ import annotations

import itertools
import math
import os
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field

from drivers.point_config import ConfigModel, Name, Num, suggest
from drivers.quality import Reason

__all__ = ["Catalogue", "FaultResult", "load_catalogue", "markdown_table", "run_catalogue"]

NonNeg = Annotated[float, Field(ge=0, allow_inf_nan=False)]
_REASONS = tuple(r.value for r in Reason if r is not Reason.NONE)
_channels = itertools.count()


class ExpectSchema(ConfigModel):
    """What the runtime must do about one fault (see the module docstring)."""

    loop: Name
    quality: list[Literal["bad", "stale", "out_of_range"]] = []
    reason: list[str] = []
    action: Literal["hold", "safe", "manual", "none"] = "none"
    alarms: list[str] = []
    recovery: NonNeg = 0.0


class FaultSchema(ConfigModel):
    name: str = Field(min_length=1)
    event: dict[str, Any]
    expect: ExpectSchema


class CatalogueSchema(ConfigModel):
    description: str = ""
    runtime_config: str
    plants: dict[Literal["modbus", "can"], str] = Field(min_length=1)
    settle: NonNeg = 10.0
    gap: Annotated[float, Field(gt=0, allow_inf_nan=False)] = 5.0
    undisturbed: dict[str, Num] = {}
    faults: list[FaultSchema] = Field(min_length=1)


@dataclass
class Fault:
    """One entry: ``transport`` the plant it is applied to, ``at``/``duration`` (device s)."""

    name: str
    event: dict[str, Any]
    transport: str
    at: float
    duration: float
    expect: ExpectSchema


@dataclass
class Catalogue:
    source: Path
    schema: CatalogueSchema
    runtime_config: Path
    plants: dict[str, Path]
    plant_drivers: dict[str, str]   # transport -> the runtime's driver it serves
    faults: list[Fault]

    @property
    def duration(self) -> float:
        """s of scan time the run takes (the last fault's slot included)."""
        last = self.faults[-1]
        return last.at + last.duration + self.schema.gap


def load_catalogue(path: str | Path, only: Iterable[str] = ()) -> Catalogue:
    """The catalogue of ``path``, checked: its schema, each fault's event (as a scenario event:
    :mod:`runtime.scenario_format`, with the plant it targets), each ``expect`` against the
    runtime's loops. ``only``: keep the faults of these names (re-timed from ``settle``)."""
    from runtime.config.loader import ConfigError, Issue, load_yaml
    from runtime.config.validate import validate_model
    from runtime.scenario_format import ScenarioError, scenario_from_data
    from sim_plant.cli import load_spec

    path = Path(path)
    doc = load_yaml(path)
    issues: list[Issue] = []
    cat = validate_model(CatalogueSchema, doc.data, (), doc, issues)
    if cat is None:
        raise ConfigError(issues)

    def refuse(at: tuple, message: str) -> None:
        issues.append(Issue(at, message, doc.mark(at)))

    folder = path.parent
    runtime_config = (folder / cat.runtime_config).resolve()
    plants = {t: (folder / f).resolve() for t, f in cat.plants.items()}
    drivers: dict[str, str] = {}
    signals: dict[str, str] = {}   # sensor/actuator name -> transport
    for t, f in plants.items():
        raw = load_yaml(f).data
        sec = raw.get(t) if isinstance(raw, Mapping) else None
        if not isinstance(sec, Mapping) or not isinstance(sec.get("driver"), str):
            refuse(("plants", t), f"{f.name} must serve a driver of runtime_config by name "
                                  f"({t}: {{driver: NAME}})")
            continue
        drivers[t] = sec["driver"]
        spec = load_spec(f)
        for key in ("inputs", "outputs"):
            for p in spec[t].get(key) or ():
                signals[p["name"]] = t
    from runtime.config.validate import load_config
    loops = set(load_config(runtime_config).loops)
    wanted = set(only)
    unknown = wanted - {f.name for f in cat.faults}
    if unknown:
        raise ValueError(f"no fault named {sorted(unknown)[0]!r} in {path.name}; faults: "
                         + ", ".join(f.name for f in cat.faults))
    faults: list[Fault] = []
    at = cat.settle
    for i, f in enumerate(cat.faults):
        if wanted and f.name not in wanted:
            continue
        where = ("faults", i, "event")
        ev = dict(f.event)
        if "at" in ev:
            refuse(where + ("at",), "a catalogue event has no 'at': the runner times it")
            continue
        if "fault" not in ev:
            refuse(where, "must be a fault event (fault: KIND, with transport, sensor or actuator)")
            continue
        try:
            scenario_from_data({"events": [{"at": 0, **ev}]}, f"{path.name} faults[{i}]")
        except ScenarioError as exc:
            refuse(where + ((exc.key,) if exc.key else ()), str(exc).split(": ", 1)[-1])
            continue
        target = ev.get("transport") or ev.get("sensor") or ev.get("actuator")
        transport = target if "transport" in ev else signals.get(target)
        if transport not in plants:
            refuse(where, f"{target!r} is not served by a plant of this catalogue "
                          f"(plants: {', '.join(plants)}; signals: {', '.join(sorted(signals))})")
            continue
        duration = ev.get("duration")
        if duration is None:
            refuse(where, "needs a duration (s): the fault must end for the loop to recover")
            continue
        if f.expect.loop not in loops:
            refuse(("faults", i, "expect", "loop"), f"{f.expect.loop!r} is not a loop of "
                   f"{runtime_config.name} ({', '.join(sorted(loops))})")
        if f.expect.quality and not f.expect.reason:
            refuse(("faults", i, "expect", "reason"), "name the reasons the PV may give")
        for j, r in enumerate(f.expect.reason):
            if r not in _REASONS:
                refuse(("faults", i, "expect", "reason", j), f"unknown reason {r!r}"
                       + (suggest(r, _REASONS) or f"; reasons: {', '.join(_REASONS)}"))
        faults.append(Fault(f.name, ev, transport, at, float(duration), f.expect))
        at += float(duration) + cat.gap
    for loop in cat.undisturbed:
        if loop not in loops:
            refuse(("undisturbed", loop), f"{loop!r} is not a loop of {runtime_config.name}")
    if issues:
        raise ConfigError(issues)
    return Catalogue(path, cat, runtime_config, plants, drivers, faults)


# ------------------------------------------------------------------------------ the run
@dataclass
class _Scan:
    t: float
    dev_t: dict[str, float]
    loops: dict[str, tuple]        # name -> (quality, reason, sp, pv, op, mode, fallback, alarms)
    runtime_alarms: frozenset
    overruns: int


@dataclass
class FaultResult:
    """What the runtime did about one fault (times in s; ``None``: did not happen)."""

    name: str
    transport: str
    loop: str
    event: dict
    duration: float
    detected: float | None
    qualities: list[str]
    reasons: list[str]
    action: str
    op_held: bool | None
    alarms: list[str]              # "name (priority)"
    recovery: float | None
    max_deviation: float           # |SP - PV| of the loop over its slot (PV units)
    others: str                    # "ok" or what was disturbed
    overruns: int
    failures: list[str] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return not self.failures

    def to_dict(self) -> dict:
        return {**asdict(self), "passed": self.passed}


def run_catalogue(cat: Catalogue, progress: Callable[[str], None] | None = None) -> list[FaultResult]:
    """Serve the plants, run the runtime through every fault in real time, check each."""
    from runtime.config.build import build
    from runtime.config.validate import load_config
    from runtime.scenario_format import scenario_from_data
    from sim_plant.cli import apply_scenario, build_device, check_point_units, load_spec
    from sim_plant.serve_can import CanPlantNode
    from sim_plant.serve_modbus import ModbusPlantServer

    say = progress or (lambda s: None)
    devices: dict[str, Any] = {}
    specs = {t: load_spec(f) for t, f in cat.plants.items()}
    for t, spec in specs.items():
        dev = build_device(spec["device"], None)
        check_point_units(dev, spec[t], t)
        events = [{"at": f.at, **f.event} for f in cat.faults if f.transport == t]
        if events:
            apply_scenario(dev, scenario_from_data({"events": events}, f"{cat.source.name} ({t})"))
        devices[t] = dev
    overrides: list[str] = []
    server = node = None
    rt = None
    try:
        if "modbus" in specs:
            server = ModbusPlantServer(devices["modbus"], specs["modbus"]["modbus"],
                                       host="127.0.0.1", port=0).start_in_thread()
            overrides.append(f"drivers.{cat.plant_drivers['modbus']}.port={server.port}")
        if "can" in specs:
            channel = f"fault-catalogue-{os.getpid()}-{next(_channels)}"
            node = CanPlantNode(devices["can"], specs["can"]["can"], interface="virtual",
                                channel=channel).start()
            d = cat.plant_drivers["can"]
            overrides += [f"drivers.{d}.interface=virtual", f"drivers.{d}.channel={channel}"]
        config = load_config(cat.runtime_config, overrides)
        rt = build(config, use_retain=False, use_journal=False, use_config_trend=False)
        ex = rt.executive
        pv_of = {b.block.name: b.pv for b in ex.loops}
        scans: list[_Scan] = []

        def record(ex, t):
            loops = {}
            for name, b in ex.blocks.items():
                s = ex.image.get(pv_of[name])
                loops[name] = (b.pv_quality.value, s.reason.value if s is not None else "no_data",
                               b.sp, b.pv, b.op, b.mode.value,
                               b.fallback.value if b.fallback else None,
                               frozenset(b.alarms.active_names()))
            scans.append(_Scan(t, {k: d.t for k, d in devices.items()}, loops,
                               frozenset(ex.alarms.active_names()), ex.scan_stats.overruns))

        ex.add_housekeeping(record)
        rt.open()
        rt.start_outputs()
        say(f"running {len(cat.faults)} faults, {cat.duration:.0f} s of real time")
        ex.run(duration=cat.duration + 1.0, open_drivers=False)
    finally:
        if rt is not None:
            rt.shutdown(planned=True)
        if node is not None:
            node.stop()
        if server is not None:
            server.stop_thread()
    priorities = _priorities(rt)
    return [_judge(cat, f, i, scans, priorities) for i, f in enumerate(cat.faults)]


def _priorities(rt) -> dict[str, str]:
    """Alarm name -> priority, from every alarm set that raised one (loops and runtime)."""
    out: dict[str, str] = {}
    sets = [rt.executive.alarms] + [b.alarms for b in rt.executive.blocks.values()]
    for s in sets:
        for name, st in s.to_dict().items():
            out.setdefault(name, st.get("priority", ""))
    return out


def _judge(cat: Catalogue, f: Fault, index: int, scans: list[_Scan],
           priorities: Mapping[str, str]) -> FaultResult:
    gap = cat.schema.gap
    start, end = f.at, f.at + f.duration
    slot = [s for s in scans if start <= s.dev_t[f.transport] < end + gap]
    fails: list[str] = []
    exp = f.expect
    loop = exp.loop
    if not slot:
        return FaultResult(f.name, f.transport, loop, f.event, f.duration, None, [], [], "none",
                           None, [], None, math.nan, "no scan in the slot", 0,
                           ["the run has no scan in this fault's slot"])
    t_start = slot[0].t
    t_end = next((s.t for s in slot if s.dev_t[f.transport] >= end), slot[-1].t)
    mine = [(s, s.loops[loop]) for s in slot]
    not_good = [(s, L) for s, L in mine if L[0] != "good"]
    detected = (not_good[0][0].t - t_start) if not_good else None
    qualities = sorted({L[0] for _, L in not_good})
    reasons = sorted({L[1] for _, L in not_good})
    actions = sorted({L[6] for _, L in mine if L[6] is not None})
    if any(L[5] == "manual" for _, L in mine) and mine[0][1][5] != "manual":
        actions.append("manual")
    action = "+".join(actions) if actions else "none"
    ops = {L[4] for _, L in not_good}
    op_held = (len(ops) == 1) if not_good else None
    raised: set[str] = set()
    for s, L in mine:
        raised |= L[7] | s.runtime_alarms
    alarms = sorted(raised)

    def normal(s: _Scan, L: tuple) -> bool:
        return L[0] == "good" and L[6] is None and not L[7] and not s.runtime_alarms

    recovery = None
    after = [(s, L) for s, L in mine if s.t >= t_end]
    for i in range(len(after)):
        if all(normal(s, L) for s, L in after[i:]):
            recovery = max(0.0, after[i][0].t - t_end)
            break
    devs = [abs(L[2] - L[3]) for _, L in mine if L[0] == "good"]
    max_dev = max(devs) if devs else math.nan
    disturbed = []
    for other in slot[0].loops:
        if other == loop:
            continue
        rows = [s.loops[other] for s in slot]
        band = cat.schema.undisturbed.get(other)
        bad = {L[0] for L in rows} - {"good"}
        if bad:
            disturbed.append(f"{other} PV {'/'.join(sorted(bad))}")
        if {L[5] for L in rows} != {rows[0][5]}:
            disturbed.append(f"{other} mode changed")
        if any(L[6] for L in rows):
            disturbed.append(f"{other} fallback")
        al = set().union(*(L[7] for L in rows))
        if al:
            disturbed.append(f"{other} alarms {', '.join(sorted(al))}")
        if band is not None:
            worst = max(abs(L[2] - L[3]) for L in rows)
            if worst > band:
                disturbed.append(f"{other} |SP-PV| {worst:.3g} > {band:g}")
    overruns = slot[-1].overruns - (scans[scans.index(slot[0]) - 1].overruns
                                    if scans.index(slot[0]) else 0)
    if overruns:
        disturbed.append(f"{overruns} scan overrun(s)")
    others = "ok" if not disturbed else "; ".join(disturbed)

    if sorted(exp.quality) != qualities:
        fails.append(f"PV quality {qualities or ['good only']}, expected {sorted(exp.quality) or ['good only']}")
    if reasons and not set(reasons) <= set(exp.reason):
        fails.append(f"reasons {reasons} not within {exp.reason}")
    if action != exp.action:
        fails.append(f"action {action}, expected {exp.action}")
    if exp.action == "hold" and op_held is False:
        fails.append(f"output not held while the PV was not good ({len(ops)} values)")
    if alarms != sorted(exp.alarms):
        fails.append(f"alarms {alarms or 'none'}, expected {sorted(exp.alarms) or 'none'}")
    if recovery is None:
        fails.append(f"not back in normal control within {gap:g} s of the fault's end")
    elif recovery > exp.recovery:
        fails.append(f"recovery {recovery:.2f} s > {exp.recovery:g} s")
    if disturbed:
        fails.append(f"others disturbed: {others}")
    shown = [f"{a} ({priorities.get(a) or '?'})" for a in alarms]
    return FaultResult(f.name, f.transport, loop, f.event, f.duration, detected, qualities,
                       reasons, action, op_held, shown, recovery, max_dev, others, overruns,
                       fails)


# --------------------------------------------------------------------------------- report
def _event_text(ev: Mapping[str, Any]) -> str:
    kind = ev["fault"]
    params = [f"{k} {v}" for k, v in ev.items()
              if k not in ("fault", "transport", "sensor", "actuator", "duration", "name")]
    target = ev.get("sensor") or ev.get("actuator") or ev.get("transport")
    return f"`{kind}`" + (f" ({', '.join(params)})" if params else "") + f" on {target}"


def markdown_table(results: list[FaultResult]) -> str:
    """The results as a Markdown table (one row per fault)."""
    def s(v: float | None) -> str:
        return "-" if v is None else f"{v:.1f}"

    lines = ["| fault | injected | s | loop | detected (s) | PV | action | alarms | recovery (s) "
             "| others | result |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        pv = ", ".join(f"{q}" for q in r.qualities) or "good"
        if r.reasons:
            pv += f" ({', '.join(r.reasons)})"
        action = r.action + (" (OP held)" if r.op_held and r.action == "hold" else "")
        lines.append(
            f"| {r.name} | {_event_text(r.event)} | {r.duration:g} | {r.loop} | {s(r.detected)} "
            f"| {pv} | {action} | {', '.join(r.alarms) or 'none'} | {s(r.recovery)} "
            f"| {r.others} | {'pass' if r.passed else 'FAIL: ' + '; '.join(r.failures)} |")
    return "\n".join(lines) + "\n"
