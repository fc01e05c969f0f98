"""Run the config commands in-process or as ``smcrt`` in a subprocess."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from runtime.cli.main import main as smcrt_main

REPO = Path(__file__).resolve().parents[2]
EXAMPLES = REPO / "config" / "examples"
INVALID = Path(__file__).resolve().parent / "invalid"


def module_args() -> list[str]:
    """How a subprocess runs ``smcrt`` from this checkout."""
    return ["-m", "runtime.cli.main"]


def smcrt_process(*args: str, **kw) -> subprocess.Popen:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, *module_args(), *args], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def smcrt(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *module_args(), *args], cwd=REPO,
                          capture_output=True, text=True, timeout=timeout)


def run_inprocess(capsys, *args: str) -> tuple[int, str, str]:
    """``smcrt args`` in this process, with the working directory at the repository root."""
    cwd = os.getcwd()
    os.chdir(REPO)
    try:
        rc = smcrt_main(list(args))
    finally:
        os.chdir(cwd)
    out = capsys.readouterr()
    return rc, out.out, out.err


def validate_edited(capsys, tmp_path, example: str, edits) -> str:
    """``smcrt validate`` of ``config/examples/EXAMPLE.yaml`` with each ``(old, new)`` of
    ``edits`` replaced once (each ``old`` must be there) and its ``sim.scenario`` made
    absolute, written as ``bad.yaml`` in ``tmp_path``; asserts that it is refused (exit 2)
    and returns the errors."""
    text = (EXAMPLES / f"{example}.yaml").read_text()
    for old, new in edits:
        assert old in text, old
        text = text.replace(old, new, 1)
    scenario = f"scenario: {example}.scenario.yaml"
    cfg = tmp_path / "bad.yaml"
    cfg.write_text(text.replace(scenario, f"scenario: {EXAMPLES / scenario[10:]}"))
    rc, out, err = run_inprocess(capsys, "validate", str(cfg))
    assert rc == 2, out
    return err


def line_of(example: str, text: str) -> int:
    """The first line (1-based) of ``config/examples/EXAMPLE.yaml`` holding ``text``."""
    lines = (EXAMPLES / f"{example}.yaml").read_text().splitlines()
    return next(i for i, line in enumerate(lines, 1) if text in line)
