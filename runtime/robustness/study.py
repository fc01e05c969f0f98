"""From a configuration and one of its loops to the cells of a robustness sweep.

* **True plant.** The loop's simulated plant where the configuration has one (the ``sim``
  driver channel whose sensor is the loop's PV), with its operating point ``u0``, ``y0``;
  else the loop's model (``K e^{-theta s}/(tau s + 1)`` or ``/(s (tau s + 1))``) around the
  loop's initial output and set point. A nonlinear sim plant cannot be scaled: refused (give
  ``plant="model"``). A channel's actuator and sensor models and its ``loads`` are not
  simulated in the sweep (said in :attr:`Study.notes`).
* **Laws.** ``kind`` or ``kind:key=value[:key=value...]`` (a tuning key overridden). A law of
  the loop's own kind without overrides keeps the configured tuning; any other is tuned on the
  configured model by its tuning rule (:func:`runtime.tuning.tune`), then overridden.
  Default: the loop's law, then every law with a tuning rule that takes the model's kind (a
  rule that refuses the model leaves its law out, with a note).
* **Scenario.** A file's (or the configuration's ``sim.scenario``) one set-point event for
  the loop and at most one ``load`` event on its PV's channel; events for other loops and
  channels are ignored, any other event of this loop is refused. Without one: a set-point step
  at 0 of 10 % of the set-point range (1 PV unit when it is unbounded) and, halfway through,
  a load of ``0.1 step/|K|`` OP units; run length ``40 (tau + theta)`` of the model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from runtime.laws import TuningError, create_law, known_kinds, law_class
from runtime.models import MAX_DEAD_TIME_SAMPLES, ProcessModel
from runtime.robustness.cell import CellSpec, Scenario
from runtime.robustness.grid import cells
from runtime.robustness.mismatch import scaled_plant
from sim_plant.plants import TransferFunction, lags


class StudyError(ValueError):
    """A sweep that cannot be set up: the message says what and where."""


@dataclass(frozen=True)
class LawVariant:
    """A law of the sweep: ``label`` as given (``spsmc:delta=0.139``), ``kind``, the tuning
    built and where each value comes from (``config``, the rule's equation, ``override``)."""

    label: str
    kind: str
    tuning: dict
    sources: dict

    def to_dict(self) -> dict:
        return {"label": self.label, "kind": self.kind, "tuning": dict(self.tuning),
                "sources": dict(self.sources)}


@dataclass
class Study:
    """A sweep ready to run: :attr:`specs` in index order, and what they were built from."""

    config: str
    loop: str
    model: ProcessModel
    plant: TransferFunction
    plant_source: str
    u0: float
    y0: float
    period: float
    laws: list[LawVariant]
    scenario: Scenario
    scenario_source: str
    grid: dict[str, tuple[float, ...]]
    noise_sd: float
    seed: int
    specs: list[CellSpec]
    notes: list[str] = field(default_factory=list)

    def describe(self) -> dict:
        return {
            "config": self.config, "loop": self.loop, "model": self.model.to_dict(),
            "period": self.period,
            "plant": {"source": self.plant_source, "num": list(self.plant.num),
                      "den": list(self.plant.den), "dead_time": self.plant.dead_time,
                      "u0": self.u0, "y0": self.y0},
            "laws": [lv.to_dict() for lv in self.laws],
            "scenario": {"source": self.scenario_source, **self.scenario.to_dict()},
            "grid": {k: list(v) for k, v in self.grid.items()},
            "noise_sd": self.noise_sd, "seed": self.seed, "notes": list(self.notes),
        }


# ----------------------------------------------------------------------------- laws
def default_laws(model: ProcessModel, configured: str) -> list[str]:
    """The loop's law, then every registered law with a tuning rule for the model's kind."""
    out = [configured]
    for k in known_kinds():
        if k == configured:
            continue
        try:
            cls = law_class(k)
        except (ValueError, ImportError):
            continue
        if model.kind in cls.model_kinds and cls.tuner is not None:
            out.append(k)
    return out


def _value(text: str):
    try:
        return float(text)
    except ValueError:
        return text


def parse_law(text: str) -> tuple[str, dict]:
    """``"kind"`` or ``"kind:key=value:key=value"`` -> ``(kind, overrides)``."""
    parts = [p.strip() for p in text.split(":")]
    kind = parts[0]
    if not kind:
        raise StudyError(f"--laws: empty law name in {text!r}")
    overrides = {}
    for p in parts[1:]:
        key, sep, value = p.partition("=")
        if not sep or not key.strip() or not value.strip():
            raise StudyError(f"--laws: {p!r} in {text!r} must be KEY=VALUE "
                             f"(e.g. spsmc:delta=0.139)")
        overrides[key.strip()] = _value(value.strip())
    return kind, overrides


def build_law(label: str, model: ProcessModel, ts: float, loop_spec) -> LawVariant:
    """The law ``label`` tuned on ``model`` (see the module docstring); :class:`StudyError`
    naming the law when it does not apply or its tuning is refused."""
    from runtime.tuning import tune

    kind, overrides = parse_law(label)
    try:
        cls = law_class(kind)
    except ValueError as exc:
        raise StudyError(f"--laws: {exc}") from None
    if model.kind not in cls.model_kinds:
        raise StudyError(f"--laws: {kind} is designed for {'/'.join(cls.model_kinds).upper()} "
                         f"models; loop {loop_spec.name}'s model is {model.kind.upper()}")
    if kind == loop_spec.schema.law:
        tuning, sources = dict(loop_spec.tuning), {k: str(v) for k, v in
                                                    loop_spec.tuning_sources.items()}
    else:
        if cls.tuner is None:
            raise StudyError(f"--laws: {kind} has no tuning rule, so it cannot be tuned on the "
                             f"model (give the loop that law with its tuning)")
        try:
            result = tune(kind, model)
        except ValueError as exc:
            raise StudyError(f"--laws: the {kind} tuning rule refused the model: {exc}") from None
        tuning, sources = dict(result.params), dict(result.sources)
    keys = cls.tuning_schema().keys
    for k, v in overrides.items():
        if k not in keys:
            raise StudyError(f"--laws: {k!r} is not a tuning key of {kind} "
                             f"(keys: {', '.join(keys)})")
        tuning[k], sources[k] = v, "override"
    try:
        create_law(kind, model, ts, **tuning)
    except (TuningError, ValueError, TypeError) as exc:
        raise StudyError(f"--laws: {label}: {exc}") from None
    return LawVariant(label, kind, tuning, sources)


# ---------------------------------------------------------------------------- plant
def _sim_channel(config, pv: str):
    """The validated channel mapping whose sensor is ``pv``, or ``None``."""
    for d in config.drivers.values():
        if d.kind != "sim":
            continue
        for ch in d.section.get("channels") or []:
            if isinstance(ch, dict) and ch.get("sensor") == pv:
                return d.name, ch
    return None


def true_plant(config, loop_spec, model: ProcessModel, use: str = "auto"):
    """``(plant, source, u0, y0, notes)``: the nominal true plant (module docstring)."""
    from sim_plant.catalog import channel

    s = loop_spec.schema
    found = _sim_channel(config, s.pv) if use == "auto" else None
    if found is None:
        tf = lags(model.gain, [model.tau], model.dead_time, integrator=model.integrating)
        why = "model" if use == "model" else "model (the configuration simulates no plant " \
                                             "for this loop)"
        return tf, why, s.initial_output, s.initial_sp, []
    drv, raw = found
    ch = channel(raw)
    if not isinstance(ch.plant, TransferFunction):
        raise StudyError(f"loop {loop_spec.name}: the simulated plant of driver {drv} (sensor "
                         f"{s.pv}) is nonlinear ({type(ch.plant).__name__}): its gain, time "
                         f"constants and dead time cannot be scaled; use the model as the "
                         f"true plant (--plant model)")
    if ch.u != s.op:
        raise StudyError(f"loop {loop_spec.name}: the sim channel of sensor {s.pv} is driven "
                         f"by {ch.u!r}, not by the loop's output {s.op!r}")
    notes = [f"not simulated in the sweep: the channel's {what}"
             for what, there in (("actuator_model", ch.actuator is not None),
                                 ("sensor_model", ch.sensor is not None),
                                 ("loads", ch.load is not None)) if there]
    return (ch.plant, f"sim driver {drv}, channel of sensor {s.pv}",
            0.0 if ch.u0 is None else float(ch.u0), float(ch.y0), notes)


# ------------------------------------------------------------------------- scenario
def default_scenario(loop_spec, model: ProcessModel, duration: float | None) -> Scenario:
    s = loop_spec.schema
    lo = -math.inf if s.sp_low is None else s.sp_low
    hi = math.inf if s.sp_high is None else s.sp_high
    step = 0.1 * (hi - lo) if math.isfinite(hi - lo) and hi > lo else 1.0
    sp = s.initial_sp + step if s.initial_sp + step <= hi else s.initial_sp - step
    t_end = 40.0 * (model.tau + model.dead_time) if duration is None else duration
    return Scenario(0.0, sp, 0.5 * t_end, 0.1 * abs(sp - s.initial_sp) / abs(model.gain), t_end)


def scenario_from_file(path: str | Path, config, loop_spec, duration: float | None) -> Scenario:
    """The loop's set-point step and load step from a scenario file (module docstring)."""
    from runtime.config.scenario import load_scenario

    sc = load_scenario(path, config)
    name, pv = loop_spec.name, loop_spec.schema.pv
    sps, loads = [], []
    for e in sc.events:
        if e.loop == name:
            if e.action != "sp":
                raise StudyError(f"{path}: events[{e.index}]: a {e.action} event on loop {name}; "
                                 f"a robustness scenario holds one sp event and at most one "
                                 f"load event for the loop")
            sps.append(e)
        elif e.sensor == pv or (e.target == loop_spec.schema.op and e.loop is None):
            if e.action != "load":
                raise StudyError(f"{path}: events[{e.index}]: a {e.action} event on {e.target}; "
                                 f"a robustness scenario holds only sp and load events")
            loads.append(e)
    if len(sps) != 1:
        raise StudyError(f"{path}: needs exactly one sp event for loop {name}, found {len(sps)}")
    if len(loads) > 1:
        raise StudyError(f"{path}: at most one load event on {pv}, found {len(loads)} "
                         f"(events[{loads[1].index}])")
    t_end = duration if duration is not None else sc.duration
    if t_end is None:
        raise StudyError(f"{path}: the scenario has no duration: give --duration S")
    sp = sps[0]
    ld = loads[0] if loads else None
    if ld is not None and not sp.at < ld.at:
        raise StudyError(f"{path}: the load (at {ld.at:g} s) must come after the set-point step "
                         f"(at {sp.at:g} s)")
    if ld is not None and not ld.at < t_end:
        raise StudyError(f"{path}: the load at {ld.at:g} s is not before the end of the run "
                         f"({t_end:g} s)")
    if not sp.at < t_end:
        raise StudyError(f"{path}: the set-point step at {sp.at:g} s is not before the end of "
                         f"the run ({t_end:g} s)")
    if float(sp.value) == loop_spec.schema.initial_sp:
        raise StudyError(f"{path}: events[{sp.index}]: sp {sp.value:g} equals the loop's "
                         f"initial_sp: no step")
    return Scenario(float(sp.at), float(sp.value), None if ld is None else float(ld.at),
                    0.0 if ld is None else float(ld.value), float(t_end))


# ---------------------------------------------------------------------------- study
def build_study(config, loop: str, *, laws: list[str] | None = None,
                gain: tuple[float, ...] = (1.0,), tau: tuple[float, ...] = (1.0,),
                dead_time: tuple[float, ...] = (1.0,), scenario: str | None = None,
                duration: float | None = None, noise_sd: float = 0.0, seed: int = 0,
                plant: str = "auto", config_scenario: bool = True) -> Study:
    """The sweep of ``loop`` of the validated ``config`` (module docstring);
    ``config_scenario=False``: the generated scenario even when the configuration has one."""
    from runtime.config.build import _loop_config

    if loop not in config.loops:
        raise StudyError(f"no loop named {loop!r}; loops: {', '.join(config.loops)}")
    if duration is not None and not (duration > 0 and math.isfinite(duration)):
        raise StudyError(f"--duration must be > 0 s, got {duration!r}")
    if not (noise_sd >= 0 and math.isfinite(noise_sd)):
        raise StudyError(f"--noise must be a finite SD >= 0 (PV units), got {noise_sd!r}")
    ls = config.loops[loop]
    model = ls.model
    ts = ls.period
    tf, source, u0, y0, notes = true_plant(config, ls, model, plant)
    if laws:
        variants = [build_law(lab, model, ts, ls) for lab in laws]
    else:
        variants = []
        for lab in default_laws(model, ls.schema.law):
            try:
                variants.append(build_law(lab, model, ts, ls))
            except StudyError as exc:       # a rule that refuses this model: said, not hidden
                notes.append(f"law {lab} left out: {str(exc).removeprefix('--laws: ')}")
    labels = [v.label for v in variants]
    if len(set(labels)) != len(labels):
        dup = next(x for x in labels if labels.count(x) > 1)
        raise StudyError(f"--laws: {dup} is given twice")
    if scenario is None and config_scenario and config.schema.sim is not None \
            and config.schema.sim.scenario:
        scenario = str(config.resolve(("sim", "scenario"), config.schema.sim.scenario))
        if duration is None and config.schema.sim.duration is not None:
            duration = config.schema.sim.duration
    if scenario is not None:
        sc, sc_source = scenario_from_file(scenario, config, ls, duration), str(scenario)
    else:
        sc, sc_source = default_scenario(ls, model, duration), "default"
    if sc.duration < 8 * ts:
        raise StudyError(f"the run of {sc.duration:g} s is under 8 samples of {ts:g} s")
    if max(dead_time) * tf.dead_time / ts > MAX_DEAD_TIME_SAMPLES:
        raise StudyError(f"dead-time factor {max(dead_time):g} gives {max(dead_time) * tf.dead_time:g} s, "
                         f"over {MAX_DEAD_TIME_SAMPLES} samples of {ts:g} s")
    if tf.dead_time == 0.0 and tuple(dead_time) != (1.0,):
        notes.append("the true plant has no dead time: the dead-time factors change nothing")
    loop_cfg = _loop_config(ls, {})
    triples = cells(tuple(gain), tuple(tau), tuple(dead_time))
    plants = {tr: scaled_plant(tf, *tr) for tr in triples}
    if (1.0, 1.0, 1.0) not in plants:
        plants[(1.0, 1.0, 1.0)] = tf
    specs: list[CellSpec] = []
    for lv in variants:
        todo = [(tr, True) for tr in triples]
        if (1.0, 1.0, 1.0) not in triples:
            todo.append(((1.0, 1.0, 1.0), False))
        for tr, on_grid in todo:
            specs.append(CellSpec(len(specs), lv.label, lv.kind, model, dict(lv.tuning), loop_cfg,
                                  ts, plants[tr], u0, y0, sc, tr, noise_sd, seed, on_grid))
    return Study(str(config.path), loop, model, tf, source, u0, y0, ts, variants, sc, sc_source,
                 {"gain": tuple(gain), "tau": tuple(tau), "dead_time": tuple(dead_time)},
                 noise_sd, seed, specs, notes)


__all__ = ["LawVariant", "Study", "StudyError", "build_law", "build_study", "default_laws",
           "default_scenario", "parse_law", "scenario_from_file", "true_plant"]
