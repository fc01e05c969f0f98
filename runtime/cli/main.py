"""Entry point of ``smcrt``.

Each command group lives in its own module with a ``register(subparsers)`` function that adds
its sub-commands and sets ``func`` on them; ``func(args) -> int`` returns the exit code.
:data:`COMMANDS` names every command, the module that registers it and its one-line summary
(the list of ``smcrt --help``): only the module of the command being run is imported, so that
``smcrt --help``, ``smcrt status`` and the other light commands never import numpy, scipy or
the configuration (a module imports what is heavy inside the command that needs it).

Conventions: results to stdout (``--json`` where offered), logs and progress to stderr,
exit code 0 on success, 1 on a failed run, 2 on bad usage or invalid input, 141 (128 +
SIGPIPE) when stdout is a pipe closed early (``smcrt status | head -1``), without a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import re
import sys

COMMANDS: dict[str, tuple[str, str]] = {
    # command: (module that registers it, summary); a module's commands are listed together
    "tune": ("runtime.cli.tune", "tuning of a law from a FOPTD/IFOPTD model"),
    "identify": ("runtime.cli.identify", "FOPTD/IFOPTD model from a step test (CSV t,u,y)"),
    "paper": ("runtime.cli.paper", "reproduce Section 4 of Camacho, Rojas, Garcia-Gabin (2007)"),
    "status": ("runtime.cli.control_cmds", "status of a running runtime (loops, tasks, drivers)"),
    "set": ("runtime.cli.control_cmds", "change a loop's set point"),
    "mode": ("runtime.cli.control_cmds", "change a loop's mode"),
    "output": ("runtime.cli.control_cmds", "set a loop's manual output (MANUAL mode)"),
    "ack": ("runtime.cli.control_cmds", "acknowledge alarms (all loops, or one)"),
    "shelve": ("runtime.cli.control_cmds", "shelve an alarm for a while (ISA-18.2)"),
    "unshelve": ("runtime.cli.control_cmds", "end the shelving of an alarm"),
    "alarms": ("runtime.cli.alarms_cmd", "the alarm journal of a configuration"),
    "plot": ("runtime.cli.plot", "PNG of SP/PV/OP from a trend CSV"),
    "validate": ("runtime.cli.config_cmds", "check a configuration file (all errors at once)"),
    "run": ("runtime.cli.config_cmds", "run a configuration in real time with its drivers"),
    "sim": ("runtime.cli.config_cmds", "lockstep simulation of a configuration with a scenario"),
    "reload": ("runtime.cli.online_cmds",
               "online change: a running runtime loads its edited configuration"),
    "diff": ("runtime.cli.online_cmds", "what a reload of a configuration would change"),
    "apply": ("runtime.cli.online_cmds",
              "put a reviewed bump-test proposal (or one loop's fragment) in service online"),
    "sim-plant": ("runtime.cli.sim_plant_cmd",
                  "serve a simulated plant over Modbus TCP and/or CAN (SIL; see docs/sil.md)"),
    "faults": ("runtime.cli.faults_cmd",
               "run a fault catalogue in SIL: each fault's handling checked (docs/fault-catalogue.md)"),
    "bench": ("runtime.cli.bench_cmd", "run the benchmarks (figures, never pass/fail)"),
    "bumptest": ("runtime.cli.bumptest",
                 "step test of a loop -> model -> tuning -> config proposal"),
    "robustness": ("runtime.cli.robustness",
                   "which law for a loop: each law over a grid of model mismatch"),
}

SIGPIPE_EXIT = 141
"""Exit code when stdout is closed early: 128 + SIGPIPE, what a shell reports for a program
killed by the signal."""

_ROLE = re.compile(r":(?:class|func|meth|mod|attr|data|exc|obj|ref):`~?([^`<]*?)(?: <[^>]*>)?`")
_LITERAL = re.compile(r"``([^`]+)``")


def plain_text(text: str) -> str:
    """Help text from a reStructuredText docstring: ``:class:`runtime.trend.TrendRecorder```
    becomes ``runtime.trend.TrendRecorder`` and a double-backquoted literal its bare text."""
    return _LITERAL.sub(r"\1", _ROLE.sub(r"\1", text))


class HelpParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose help and usage are plain text (the descriptions are the
    command modules' docstrings, written in reStructuredText)."""

    def format_help(self) -> str:
        return plain_text(super().format_help())

    def format_usage(self) -> str:
        return plain_text(super().format_usage())


class _Commands:
    """What a module's ``register`` receives: ``add_parser(name, ...)`` adds the command with
    its summary from :data:`COMMANDS`."""

    def __init__(self, action) -> None:
        self._action = action

    def add_parser(self, name: str, **kwargs) -> argparse.ArgumentParser:
        return self._action.add_parser(name, help=COMMANDS[name][1], **kwargs)


def _command_in(argv: list[str]) -> str | None:
    """The command of ``argv``: its first word that is not an option (``smcrt`` itself takes
    no option with a value)."""
    return next((a for a in argv if not a.startswith("-")), None)


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The parser of ``smcrt``. With ``argv``, only the module of its command is imported and
    registered (the other commands are names with their summaries); without, every module."""
    parser = HelpParser(
        prog="smcrt",
        description="smc-runtime: sliding-mode dead-time control laws, runtime and tools",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0,
                        help="more log output on stderr (repeat for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    command = None if argv is None else _command_in(argv)
    wanted = None if command not in COMMANDS else COMMANDS[command][0]
    registered: set[str] = set()
    for name, (module, summary) in COMMANDS.items():
        if argv is None or module == wanted:
            if module not in registered:
                importlib.import_module(module).register(_Commands(sub))
                registered.add(module)
        else:
            sub.add_parser(name, help=summary, add_help=False)
    return parser


def _run(argv: list[str]) -> int:
    parser = build_parser(argv)
    args, extra = parser.parse_known_args(argv)
    if "--" in argv and getattr(args, "accepts_extra", False):
        # what follows '--' is the command's pass-through (smcrt bench sil -- --repeat 1), also
        # when a positional nargs='*' would otherwise swallow it as more positionals
        cut = argv.index("--")
        args, extra = parser.parse_known_args(argv[:cut])
        extra = [*extra, "--", *argv[cut + 1:]]
    if extra:
        if not getattr(args, "accepts_extra", False):
            parser.error(f"unrecognized arguments: {' '.join(extra)}")
        args.extra = extra[1:] if extra[0] == "--" else extra
    else:
        args.extra = []
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose, 2),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    if args.verbose < 2:
        # pymodbus logs an ERROR line for every timeout (once per scan for a dead device);
        # the drivers report the same as quality and counters, so keep its own log quiet.
        logging.getLogger("pymodbus").setLevel(logging.CRITICAL)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


def main(argv: list[str] | None = None) -> int:
    try:
        try:
            return _run(sys.argv[1:] if argv is None else list(argv))
        finally:        # what is still buffered goes now, where a closed pipe is caught
            sys.stdout.flush()
    except BrokenPipeError:
        # stdout's reader is gone (``| head``): nothing more to say, and the interpreter's own
        # flush at exit must not fail again on the same pipe
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return SIGPIPE_EXIT


if __name__ == "__main__":
    sys.exit(main())
