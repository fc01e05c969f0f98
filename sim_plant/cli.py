"""``python -m sim_plant SPEC`` (or ``smcrt sim-plant SPEC``): the plant simulator as a process of its own.

The simulator stands in for the plant *and* its I/O device: it serves the sensors and actuators
of a simulated device as the device the runtime's configuration describes, over Modbus TCP
(:mod:`sim_plant.serve_modbus`) and/or a CAN node (:mod:`sim_plant.serve_can`). Lockstep or
real time follows the driver configuration (a ``lockstep`` key: lockstep, see
:mod:`drivers.lockstep`; none: real time).

SPEC is a YAML (or JSON) file, read as the runtime reads its configuration
(:func:`runtime.config.loader.load_yaml`: ``!include FILE`` anywhere, every refusal printed as
``FILE:LINE:COL: key.path: message``, exit status 2)::

    device:                       # the simulated plant: the grammar of the 'sim' driver
      dt: 0.1                     # internal step, s (default: the lockstep period)
      seed: 0                     # of the sensors' noise
      channels:                   # y = y0 + G(s) (u - u0 + load), see sim_plant.catalog
        - {plant: eq38, actuator: u, sensor: y, loads: [[100, 0.1]]}   # load steps [t, value]
      # or, any device with advance_to/read/write:
      # factory: "package.module:function"
      # options: {...}            # keyword arguments of the factory
    runtime_config: plant.yaml    # optional: the runtime's config file, for 'driver:' below
    modbus:                       # the runtime's Modbus driver config (same keys) ...
      driver: io1                 # ... or the name of a driver in runtime_config
      comm_timeout: 5             # optional, s: an actuator not written for 5 s goes to ...
      comm_safe: {fcv: 0}         # ... its safe value (raw; default 0); real time only
    can:                          # the runtime's CAN driver config, or {driver: NAME}
      driver: can1
    scenario: faults.yaml         # optional: a scenario file (relative to SPEC) or mapping
    plc:                          # optional: fallback PLCs in front of the plant (sim_plant.plc)
      - {heartbeat: hb, runtime_output: u, pv: y, track: plc_u, in_control: plc_active,
         kp: 2.0, ti: 3.0}

Channels, plants and their actuator and sensor models are those of :mod:`sim_plant.catalog`
(``docs/sim-plant.md``): unknown keys are refused at their line, with a suggestion.

Options: ``--modbus HOST:PORT`` (listen there; port 0 = ephemeral), ``--can INTERFACE:CHANNEL``
(e.g. ``socketcan:vcan0``); a section of SPEC without its option is served at its own
``host``/``port`` or ``interface``/``channel``. ``--scenario FILE`` (or SPEC's ``scenario``)
schedules the device events of a scenario (:mod:`runtime.scenario_format`: loads, disturbances,
noise, sensor/actuator faults and the transport faults the servers implement: CAN frames stop
or delayed, Modbus server down and back) on the device's clock, from the first advance; its
loop events (set points, modes) are for the runtime's command path and are not applied here.
A scenario needs a device with a schedule (the ``channels`` device, or a factory returning a
:class:`~sim_plant.device.PlantDevice`). When every transport is up the process prints
one line ``READY modbus=HOST:PORT can=INTERFACE:CHANNEL`` on stdout (what a test or a script
waits for) and runs until SIGINT/SIGTERM. An address it cannot listen on is one line on
stderr (``sim-plant: cannot listen on 127.0.0.1:5020: address in use``) and exit status 2.
"""

from __future__ import annotations

import argparse
import asyncio
import importlib
import errno
import logging
import signal
import socket
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from drivers.base import ConfigKeyError
from drivers.point_config import suggest

__all__ = ["ListenError", "add_serve_arguments", "apply_scenario", "build_device",
           "check_point_units", "load_spec", "main", "register", "run_serve"]

log = logging.getLogger("sim_plant")


def build_device(spec: Any, default_dt: float | None = None) -> Any:
    """The simulated device of a SPEC's ``device`` section (see the module docstring): the
    plant grammar's :func:`sim_plant.catalog.device`, or a ``factory``'s device.
    :class:`~drivers.base.ConfigKeyError` (path within the section) when it is refused."""
    from sim_plant import catalog

    if isinstance(spec, Mapping) and "factory" in spec:
        for k in spec:
            if k not in _FACTORY_KEYS:
                raise ConfigKeyError((k,), "unknown key of a factory device"
                                     + (suggest(k, _FACTORY_KEYS)
                                        or f"; keys: {', '.join(_FACTORY_KEYS)}"))
        target = spec["factory"]
        module, _, attr = str(target).partition(":")
        if not isinstance(target, str) or not attr:
            raise ConfigKeyError(("factory",), f"expected 'package.module:function' (got "
                                               f"{target!r})")
        options = spec.get("options", {})
        if not isinstance(options, Mapping):
            raise ConfigKeyError(("options",), "must be a mapping of the factory's keyword "
                                               "arguments")
        try:
            factory = getattr(importlib.import_module(module), attr)
        except (ImportError, AttributeError) as exc:
            raise ConfigKeyError(("factory",), f"cannot load {target}: {exc}") from None
        return factory(**dict(options))
    return catalog.device(spec, default_dt)


_FACTORY_KEYS = ("factory", "options")
_SPEC_KEYS = ("description", "device", "runtime_config", "modbus", "can", "scenario", "plc")


def _lockstep_period(spec: Mapping[str, Any]) -> float | None:
    """The lockstep period of the SPEC's transports (``None``: real time); ``ValueError`` when
    they differ."""
    from drivers.lockstep import CanLockstep, ModbusLockstep

    periods = []
    if spec.get("modbus") and spec["modbus"].get("lockstep"):
        periods.append(ModbusLockstep.from_config(spec["modbus"]["lockstep"]).period)
    if spec.get("can") and spec["can"].get("lockstep"):
        periods.append(CanLockstep.from_config(spec["can"]["lockstep"]).period)
    if len(set(periods)) > 1:
        raise ValueError(f"lockstep periods differ between transports: {periods}")
    return periods[0] if periods else None


def _relative_to(section: dict[str, Any], folder: Path) -> dict[str, Any]:
    """``section`` with a relative ``dbc`` path made absolute against ``folder``."""
    dbc = section.get("dbc")
    if isinstance(dbc, str) and dbc and not Path(dbc).is_absolute():
        section["dbc"] = str((folder / dbc).resolve())
    return section


def load_spec(path: str | Path) -> dict[str, Any]:
    """SPEC read with the runtime's loader (:func:`runtime.config.loader.load_yaml`:
    ``!include``, positions), its device checked by the plant grammar, ``driver: NAME``
    sections resolved against ``runtime_config`` and file paths made absolute: a ``dbc``
    relative to the file that names it (the runtime's config for a driver taken from it, else
    the SPEC), ``scenario`` relative to the SPEC.

    :class:`~runtime.config.loader.ConfigError` with the file, line and column of a refusal.
    """
    from runtime.config.loader import ConfigError, Issue, load_yaml

    path = Path(path)
    doc = load_yaml(path)

    def refuse(at: tuple, message: str, *, key: bool = False, in_doc=doc) -> ConfigError:
        return ConfigError([Issue(at, message, in_doc.mark(at, key=key))])


    if not isinstance(doc.data, Mapping):
        raise refuse((), "a SPEC is a mapping with 'device' and a 'modbus' and/or 'can' section")
    spec = dict(doc.data)
    for k in spec:
        if k not in _SPEC_KEYS:
            raise refuse((k,), "unknown key" + (suggest(k, _SPEC_KEYS)
                                                or f"; keys: {', '.join(_SPEC_KEYS)}"), key=True)
    if "device" not in spec:
        raise refuse(("device",), "required key is missing (the simulated plant)")
    if not spec.get("modbus") and not spec.get("can"):
        raise refuse((), "nothing to serve: give a 'modbus' and/or a 'can' section")
    runtime_doc = runtime_path = None
    for section in ("modbus", "can"):
        sec = spec.get(section)
        if sec is not None and not isinstance(sec, Mapping):
            raise refuse((section,), "must be a mapping: the runtime's driver config or "
                                     "{driver: NAME}")
        if isinstance(sec, Mapping) and "driver" in sec:
            if runtime_doc is None:
                if not isinstance(spec.get("runtime_config"), str):
                    raise refuse((section, "driver"), "needs 'runtime_config' (the runtime's "
                                                      "configuration file)")
                runtime_path = (Path(doc.source_file(("runtime_config",))).parent
                                / spec["runtime_config"]).resolve()
                runtime_doc = load_yaml(runtime_path)
            data = runtime_doc.data if isinstance(runtime_doc.data, Mapping) else {}
            drivers = data.get("drivers") if isinstance(data.get("drivers"), Mapping) else {}
            name = sec["driver"]
            if name not in drivers:
                raise refuse((section, "driver"), f"{name!r} is not a driver of "
                             f"{spec['runtime_config']}{suggest(name, drivers)} (drivers: "
                             f"{', '.join(drivers) or 'none'})")
            # a file the runtime's driver names (its DBC) is relative to the runtime's config,
            # as the runtime itself reads it; one the SPEC names, relative to the SPEC
            base = _relative_to(dict(drivers[name]), runtime_path.parent)
            own = {k: v for k, v in sec.items() if k != "driver"}
            spec[section] = {**base, **_relative_to(own, Path(doc.source_file((section,))).parent)}
        elif isinstance(sec, Mapping):
            spec[section] = _relative_to(dict(sec), Path(doc.source_file((section,))).parent)
    if isinstance(spec.get("modbus"), Mapping):
        from sim_plant.serve_modbus import comm_watchdog_errors

        sec = spec["modbus"]
        outputs = [o.get("name") for o in sec.get("outputs") or () if isinstance(o, Mapping)]
        issues = [Issue(("modbus",) + at, msg, doc.mark(("modbus",) + at))
                  for at, msg in comm_watchdog_errors(sec, outputs)]
        if issues:
            raise ConfigError(issues)
    sc = spec.get("scenario")
    if isinstance(sc, str):
        spec["scenario"] = str((Path(doc.source_file(("scenario",))).parent / sc).resolve())
    elif sc is not None and not isinstance(sc, Mapping):
        raise refuse(("scenario",), "must be a file name or a mapping of scenario data")
    try:
        period = _lockstep_period(spec)
    except ValueError as exc:
        raise refuse((), str(exc)) from None
    if not (isinstance(spec["device"], Mapping) and "factory" in spec["device"]):
        try:        # checked (and simulated once) now, built again by serve()
            build_device(spec["device"], period)
        except ConfigKeyError as exc:
            at = ("device",) + exc.path
            raise refuse(at, exc.message, key=exc.message.startswith("unknown key")) from None
    if spec.get("plc") is not None:
        from runtime.config.validate import validate_model
        from sim_plant.plc import PlcSchema, plc_device
        if not isinstance(spec["plc"], list) or not spec["plc"]:
            raise refuse(("plc",), "must be a list of fallback PLCs, one per loop")
        issues: list = []
        for i, body in enumerate(spec["plc"]):
            validate_model(PlcSchema, body, ("plc", i), doc, issues)
        if issues:
            raise ConfigError(issues)
        try:
            plc_device(None, spec["plc"])
        except ConfigKeyError as exc:
            at = ("plc",) + exc.path
            raise refuse(at, exc.message, key=exc.message.startswith("unknown key")) from None
        for at, message in _plc_signals(spec):
            raise refuse(("plc",) + at, message)
    return spec


def _plc_signals(spec: Mapping[str, Any]) -> list[tuple[tuple, str]]:
    """Signals of the ``plc`` entries that the served driver does not have in the direction
    they need: ``(path within plc, message)``."""
    sec = spec.get("modbus") or spec.get("can") or {}
    names = {d: {p.get("name") for p in sec.get(d) or () if isinstance(p, Mapping)}
             for d in ("inputs", "outputs")}
    out = []
    for i, body in enumerate(spec["plc"]):
        for key, direction in (("heartbeat", "outputs"), ("runtime_output", "outputs"),
                               ("track", "inputs"), ("in_control", "inputs")):
            v = body.get(key)
            if v not in names[direction]:
                out.append(((i, key), f"{v!r} is not one of the served driver's {direction} "
                                      f"({', '.join(sorted(map(str, names[direction])))})"))
    return out


def apply_scenario(device: Any, scenario: Any) -> Any:
    """Schedule the device events of ``scenario`` (a file name, a mapping of scenario data or a
    :class:`~runtime.scenario_format.ScenarioFile`) on ``device``; the parsed scenario is
    returned. ``ValueError`` (a :class:`~runtime.scenario_format.ScenarioError`) when it does
    not parse or does not fit the device."""
    from runtime.scenario_format import ScenarioFile, load_scenario, scenario_from_data

    if isinstance(scenario, ScenarioFile):
        sc = scenario
    elif isinstance(scenario, Mapping):
        sc = scenario_from_data(scenario, "<spec scenario>")
    else:
        sc = load_scenario(scenario)
    if not callable(getattr(device, "at", None)):
        raise ValueError(f"scenario {sc.source}: the device {type(device).__name__} has no "
                         "schedule (at); use the channels device or a PlantDevice factory")
    sc.apply(device)
    skipped = sc.commands()
    if skipped:
        log.info("scenario %s: %d loop events are for the runtime, not applied here",
                 sc.source, len(skipped))
    return sc


def _host_port(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    return host, int(port)


def _if_channel(text: str) -> tuple[str, str]:
    interface, sep, channel = text.partition(":")
    if not sep or not interface or not channel:
        raise argparse.ArgumentTypeError(f"expected INTERFACE:CHANNEL, got {text!r}")
    return interface, channel


async def serve(spec: Mapping[str, Any], modbus: tuple[str, int] | None = None,
                can_bus: tuple[str, str] | None = None, realtime_step: float = 0.01,
                stop: asyncio.Event | None = None, scenario: Any = None) -> int:
    """Serve SPEC until ``stop`` is set (or SIGINT/SIGTERM); ``scenario`` (default: SPEC's
    ``scenario``) is scheduled on the device first."""
    period = _lockstep_period(spec)
    if spec.get("modbus") and spec.get("can"):
        raise ValueError("one device behind both Modbus and CAN would be ticked twice per scan; "
                         "run one simulator per transport")
    device = build_device(spec["device"], period)
    if spec.get("plc") is not None:
        from sim_plant.plc import plc_device
        device = plc_device(device, spec["plc"])
    for transport in ("modbus", "can"):
        if spec.get(transport):
            check_point_units(device, spec[transport], transport)
    scenario = scenario if scenario is not None else spec.get("scenario")
    if scenario is not None:
        apply_scenario(device, scenario)
    stop = stop or asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            loop.add_signal_handler(sig, stop.set)
        except (NotImplementedError, RuntimeError):  # not the main thread
            pass
    ready: list[str] = []
    server = node = None
    try:
        if spec.get("modbus"):
            from sim_plant.serve_modbus import ModbusPlantServer

            cfg = spec["modbus"]
            host, port = modbus or (cfg.get("host", "127.0.0.1"), int(cfg.get("port", 502)))
            server = ModbusPlantServer(device, cfg, host=host, port=port, realtime_step=realtime_step)
            pymodbus_log = logging.getLogger("pymodbus.logging")
            pymodbus_log.addFilter(_no_start_failure)     # reported below, in one line
            try:
                await server.start()
            except (OSError, RuntimeError) as exc:      # pymodbus: "Could not start listen"
                server = None
                raise ListenError(host, port, exc) from None
            finally:
                pymodbus_log.removeFilter(_no_start_failure)
            ready.append(f"modbus={host}:{server.port}")
        if spec.get("can"):
            from sim_plant.serve_can import CanPlantNode

            cfg = spec["can"]
            interface, channel = can_bus or (cfg.get("interface", "socketcan"), cfg.get("channel", "vcan0"))
            try:
                node = CanPlantNode(device, cfg, interface=interface, channel=channel,
                                    realtime_step=realtime_step).start()
            except (OSError, can_error()) as exc:
                raise ListenError(interface, channel, exc, what="open the CAN bus") from None
            ready.append(f"can={interface}:{channel}")
        print("READY " + " ".join(ready), flush=True)
        await stop.wait()
    finally:
        if node is not None:
            node.stop()
        if server is not None:
            await server.stop()
    return 0


def check_point_units(device: Any, section: Mapping[str, Any], transport: str) -> None:
    """``ValueError`` when a point of the shared driver config and the device disagree on what
    the wire carries: the point has a ``scaling`` (raw <-> EU) but the device gives (sensor)
    or takes (actuator) the signal in EU, so the runtime would read 20 % as 20 counts; or the
    device is raw (a transmitter, an actuator scaling) and the point has none. A device
    without ``units()`` (a factory's) keeps its own contract."""
    from drivers.scaling import Identity, scaling_from_config

    units = device.units() if callable(getattr(device, "units", None)) else {}
    wrong = []
    for key, model in (("inputs", "sensor_model transmitter"),
                       ("outputs", "actuator_model scaling")):
        for point in section.get(key) or ():
            if not isinstance(point, Mapping) or point.get("name") not in units:
                continue
            name, unit = point["name"], units[point["name"]]
            scaled = not isinstance(scaling_from_config(point.get("scaling")), Identity)
            if unit == "eu" and scaled:
                wrong.append(f"{name!r} has a scaling but its channel has no {model}, so the "
                             f"EU number would go on the wire as the raw value")
            elif unit == "raw" and not scaled:
                wrong.append(f"{name!r} has no scaling but its channel has a {model}, so the "
                             f"runtime would take the raw value as EU")
    if wrong:
        raise ValueError(f"{transport}: the driver points and the device disagree: "
                         + "; ".join(wrong))


class ListenError(OSError):
    """A transport could not be opened: ``cannot listen on HOST:PORT: REASON`` (a TCP port
    in use, an address not of this host) or ``cannot open the CAN bus INTERFACE:CHANNEL``."""

    def __init__(self, host: str, port: Any, exc: BaseException, *, what: str = "listen on"):
        reason = _listen_reason(host, port, exc) if what == "listen on" else str(exc)
        super().__init__(f"cannot {what} {host}:{port}: {reason}")


def _listen_reason(host: str, port: int, exc: BaseException) -> str:
    """Why ``host:port`` cannot be listened on: the OS's answer to a bind there (pymodbus
    reports only "Could not start listen")."""
    if isinstance(exc, OSError) and exc.errno is not None:
        err = exc
    else:
        try:
            with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
                s.bind((host, port))
            return str(exc)
        except OSError as probe:
            err = probe
    if err.errno == errno.EADDRINUSE:
        return "address in use"
    return (err.strerror or str(err)).lower()


def _no_start_failure(record: logging.LogRecord) -> bool:
    """pymodbus's own warning of a failed listen (:class:`ListenError` says it instead)."""
    return not str(record.msg).startswith("Failed to start server")


def can_error() -> type[BaseException]:
    """python-can's base exception (imported only when a CAN section is served)."""
    import can

    return can.CanError


def add_serve_arguments(p: argparse.ArgumentParser) -> None:
    """The arguments of ``serve`` (SPEC, --modbus, --can, ...), for ``smcrt sim-plant SPEC``
    to reuse with :func:`run_serve` as its ``func``."""
    p.add_argument("spec", help="simulator SPEC file (YAML or JSON; see python -m sim_plant -h)")
    p.add_argument("--modbus", type=_host_port, metavar="HOST:PORT",
                   help="serve the spec's 'modbus' section here (port 0: ephemeral)")
    p.add_argument("--can", type=_if_channel, metavar="INTERFACE:CHANNEL",
                   help="serve the spec's 'can' section on this python-can bus (socketcan:vcan0)")
    p.add_argument("--scenario", metavar="FILE",
                   help="scenario YAML whose device events (loads, faults, ...) the simulator "
                        "applies (overrides the spec's 'scenario')")
    p.add_argument("--realtime-step", type=float, default=0.01, metavar="S",
                   help="wall-clock step of real-time mode (s, default 0.01)")
    p.add_argument("--log-level", default="WARNING", help="logging level (default WARNING)")


def run_serve(args: argparse.Namespace) -> int:
    """Run ``serve`` from parsed arguments; exit status 0, or 2 on a configuration error."""
    logging.basicConfig(level=getattr(logging, str(args.log_level).upper(), logging.WARNING),
                        format="%(asctime)s %(name)s %(levelname)s %(message)s", stream=sys.stderr)
    from runtime.config.loader import ConfigError

    try:
        spec = load_spec(args.spec)
        if args.modbus and not spec.get("modbus"):
            raise ValueError("--modbus given but the spec has no 'modbus' section")
        if args.can and not spec.get("can"):
            raise ValueError("--can given but the spec has no 'can' section")
        return asyncio.run(serve(spec, args.modbus, args.can, args.realtime_step,
                                 scenario=getattr(args, "scenario", None)))
    except ConfigError as exc:
        for issue in exc.issues:
            print(issue, file=sys.stderr)
        print(f"sim-plant: {args.spec}: {len(exc.issues)} error(s); nothing was started",
              file=sys.stderr)
        return 2
    except ListenError as exc:
        print(f"sim-plant: {exc}", file=sys.stderr)
        return 2
    except (OSError, ValueError, KeyError, TypeError) as exc:
        print(f"sim-plant: error: {exc}", file=sys.stderr)
        return 2


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m sim_plant SPEC [options]``; ``python -m sim_plant serve SPEC [options]`` is
    the same (the word ``serve`` is optional, kept for scripts that spell it)."""
    args_in = list(sys.argv[1:] if argv is None else argv)
    if args_in[:1] == ["serve"]:
        args_in = args_in[1:]
    parser = argparse.ArgumentParser(prog="python -m sim_plant", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_serve_arguments(parser)
    args = parser.parse_args(args_in)
    return int(run_serve(args))
