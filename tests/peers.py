"""Independent peer programs for the interoperability tests: found here, or the test is
skipped with the reason, or failed.

``SMCRT_PEERS`` selects the policy: ``auto`` (default: a test whose peer is missing is skipped,
saying which Debian package brings it), ``require`` (CI: ``.ci/run`` sets it once
``.ci/peer-packages.sh`` installed the packages, so a missing peer is a failure, not a silent
skip), ``off`` (skip every peer test).
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

__all__ = ["build_with_libmodbus", "missing", "peer_program", "policy"]


def policy(variable: str = "SMCRT_PEERS") -> str:
    """The policy in the environment ``variable``: ``auto``, ``require`` or ``off``."""
    value = os.environ.get(variable, "auto")
    if value not in ("auto", "require", "off"):
        raise pytest.UsageError(f"{variable}={value!r}: expected auto, require or off")
    return value


def missing(what: str, variable: str = "SMCRT_PEERS") -> None:
    """Skip the test for ``what`` is missing, or fail it under ``variable=require``."""
    if policy(variable) == "require":
        pytest.fail(f"{variable}=require: {what}", pytrace=False)
    pytest.skip(what)




def peer_program(name: str, package: str) -> str:
    """The path of program ``name`` (from Debian package ``package``)."""
    if policy() == "off":
        pytest.skip("SMCRT_PEERS=off")
    path = shutil.which(name)
    if path is None:
        missing(f"{name} not found (Debian package {package}, .ci/peer-packages.sh)")
    return path


def build_with_libmodbus(source: Path, out: Path) -> Path:
    """``source`` (C) compiled with ``cc`` against libmodbus into the program ``out``."""
    cc = peer_program("cc", "gcc")
    pkg = peer_program("pkg-config", "pkgconf")
    flags = subprocess.run([pkg, "--cflags", "--libs", "libmodbus"], capture_output=True,
                           text=True)
    if flags.returncode != 0:
        missing("libmodbus not found by pkg-config (Debian package libmodbus-dev, "
                ".ci/peer-packages.sh)")
    built = subprocess.run([cc, "-Wall", "-Werror", "-o", str(out), str(source),
                            *flags.stdout.split()], capture_output=True, text=True)
    assert built.returncode == 0, built.stderr            # our source: never a skip
    return out
