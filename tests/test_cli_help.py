"""`smcrt --help` and the help of every command: plain text (no reStructuredText markup), a
light start-up (no numpy, scipy, pydantic, ... on the help and control-socket paths), and a
quiet exit when stdout is a pipe closed early (`smcrt status | head -1`)."""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys

import pytest

from runtime.cli.main import COMMANDS, SIGPIPE_EXIT, build_parser, plain_text
from tests.commission.test_live import runtime_process  # noqa: F401  (a fixture)
from tests.config.cli import REPO

HEAVY = ("numpy", "scipy", "matplotlib", "pydantic", "pymodbus", "can", "asyncua", "yaml",
         "rich")
"""Modules the help and the control-socket client must not import (each costs 0.1-2 s)."""

MARKUP = re.compile(r"``|:(?:class|func|meth|mod|attr|data|exc|obj|ref):`")

_PROBE = """\
import json, sys
from runtime.cli.main import main
try:
    rc = main(json.loads(sys.argv[1]))
except SystemExit as exc:
    rc = exc.code
print(json.dumps({"rc": rc, "heavy": [m for m in json.loads(sys.argv[2]) if m in sys.modules]}),
      file=sys.stderr)
"""


def _imports(*argv: str) -> dict:
    """Run ``smcrt ARGV`` in a fresh interpreter and report its exit code and which of
    :data:`HEAVY` it imported."""
    out = subprocess.run([sys.executable, "-c", _PROBE, json.dumps(list(argv)), json.dumps(HEAVY)],
                         cwd=REPO, capture_output=True, text=True, timeout=120)
    return json.loads(out.stderr.strip().splitlines()[-1])


@pytest.mark.parametrize("argv", [["--help"], ["status", "--help"], ["set", "--help"]])
def test_help_imports_no_heavy_module(argv):
    got = _imports(*argv)
    assert got == {"rc": 0, "heavy": []}


def test_status_client_imports_no_heavy_module(tmp_path):
    got = _imports("status", "--socket", str(tmp_path / "none.sock"))
    assert got == {"rc": 3, "heavy": []}        # 3: no runtime listening


def test_the_command_list_is_the_registered_commands():
    sub = _subcommands(build_parser())
    assert list(sub) == list(COMMANDS)
    for name, parser in sub.items():
        assert parser.prog == f"smcrt {name}"


def _subcommands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    (action,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(action.choices)


def test_no_restructuredtext_in_any_help():
    parser = build_parser()
    texts = {"smcrt": parser.format_help()}
    texts.update({f"smcrt {n}": p.format_help() for n, p in _subcommands(parser).items()})
    assert len(texts) == len(COMMANDS) + 1
    bad = {name: MARKUP.findall(text) for name, text in texts.items() if MARKUP.search(text)}
    assert bad == {}
    # the descriptions taken from docstrings are there, only without markup
    assert "runtime.trend.TrendRecorder" in texts["smcrt plot"]
    assert "smcrt tune LAW --gain K" in texts["smcrt tune"]


def test_help_through_the_real_cli_is_plain():
    for argv in (["--help"], ["plot", "--help"], ["identify", "--help"]):
        out = subprocess.run([sys.executable, "-m", "runtime.cli.main", *argv], cwd=REPO,
                             capture_output=True, text=True, timeout=120)
        assert out.returncode == 0, out.stderr
        assert out.stdout.startswith("usage: smcrt") and not MARKUP.search(out.stdout)


def test_plain_text_drops_roles_and_literals():
    assert plain_text("see :class:`runtime.trend.TrendRecorder` and ``smcrt plot``") == \
        "see runtime.trend.TrendRecorder and smcrt plot"
    assert plain_text(":meth:`~runtime.identify.IdentificationResult.to_dict`") == \
        "runtime.identify.IdentificationResult.to_dict"
    assert plain_text("a `single` backquote and 2 ** 3 stay") == \
        "a `single` backquote and 2 ** 3 stay"


# -- stdout closed early ----------------------------------------------------------------------

def _closed_stdout(*argv: str) -> subprocess.CompletedProcess:
    """``smcrt ARGV`` with its stdout a pipe whose reader is gone before it writes (what
    ``| head -1`` leaves once head has its line)."""
    proc = subprocess.Popen([sys.executable, "-m", "runtime.cli.main", *argv], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    proc.stdout.close()
    err = proc.stderr.read()
    proc.wait(120)
    return subprocess.CompletedProcess(proc.args, proc.returncode, "", err)


def test_help_into_a_closed_pipe_exits_quietly():
    for argv in (["--help"], ["status", "--help"]):
        out = _closed_stdout(*argv)
        # argparse itself ignores a failed write of the help (0); 141 if it ever stops doing so
        assert out.returncode in (0, SIGPIPE_EXIT) and out.stderr == "", out.stderr


def test_help_piped_into_head_prints_the_first_line():
    out = subprocess.run(f"'{sys.executable}' -m runtime.cli.main --help | head -1", shell=True,
                         cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.stdout == "usage: smcrt [-h] [-v] COMMAND ...\n" and out.stderr == ""


def test_status_into_a_closed_pipe_exits_quietly(runtime_process):
    sock = str(runtime_process[1])      # `smcrt run` of a config with a control socket
    full = subprocess.run([sys.executable, "-m", "runtime.cli.main", "status", "--socket", sock],
                          cwd=REPO, capture_output=True, text=True, timeout=120)
    assert full.returncode == 0 and "tic1" in full.stdout, full.stderr
    for argv in (["status", "--socket", sock], ["status", "--socket", sock, "--json"]):
        out = _closed_stdout(*argv)
        assert out.returncode == SIGPIPE_EXIT and out.stderr == "", out.stderr
