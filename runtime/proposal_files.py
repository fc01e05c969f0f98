"""The proposal files beside a running configuration, found by the runtime itself.

A proposal for loop ``LOOP`` of the configuration ``DIR/STEM.yaml`` is the file
``DIR/STEM.LOOP.proposal.yaml`` (what ``smcrt bumptest`` writes by default) or
``DIR/STEM.LOOP.LABEL.proposal.yaml`` (another one for the same loop, e.g. a hand-written
fragment ``{loops: {LOOP: {...}}}``); ``LOOP`` must be a loop that runs. Only regular files
(no symbolic link, nothing hidden) of at most :data:`MAX_BYTES` are listed.

:func:`listing` is what the control socket's ``proposals`` op answers; :func:`resolve` turns a
*name* given by a client (the web faceplate's, hostile input) into a path only when
:func:`listing` lists that very name: no path, no traversal, no other directory.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

__all__ = ["MAX_BYTES", "SUFFIX", "listing", "loop_of", "resolve"]

SUFFIX = ".proposal.yaml"
MAX_BYTES = 1 << 20
"""Largest proposal file listed (bytes)."""


def loop_of(config: str | os.PathLike, name: str, loops) -> str | None:
    """The loop the file name ``name`` proposes for (one of ``loops``) when it follows the
    pattern of the module docstring beside ``config``, else ``None``."""
    stem = Path(config).stem
    if not (name.startswith(stem + ".") and name.endswith(SUFFIX)) or "/" in name:
        return None
    middle = name[len(stem) + 1:-len(SUFFIX)]
    loop = middle.split(".", 1)[0]
    return loop if loop in loops else None


def listing(config: str | os.PathLike, loops, loop: str | None = None) -> list[dict]:
    """The proposals beside ``config`` for the running ``loops`` (names), or for ``loop``
    only: ``{"name", "loop", "bytes", "mtime"}`` (``mtime``: wall-clock s), by name."""
    folder = Path(config).resolve().parent
    out = []
    try:
        entries = sorted(os.scandir(folder), key=lambda e: e.name)
    except OSError:
        return out
    for e in entries:
        lp = loop_of(config, e.name, loops)
        if lp is None or loop is not None and lp != loop:
            continue
        try:
            st = e.stat(follow_symlinks=False)
        except OSError:
            continue
        if not stat.S_ISREG(st.st_mode) or st.st_size > MAX_BYTES:
            continue
        out.append({"name": e.name, "loop": lp, "bytes": st.st_size, "mtime": st.st_mtime})
    return out


def resolve(config: str | os.PathLike, loops, name, loop: str | None = None) -> Path:
    """The path of the listed proposal ``name`` (for ``loop`` when given); ``ValueError``
    saying why otherwise (not a name, not listed)."""
    if not isinstance(name, str) or not name:
        raise ValueError("a proposal is named by its file name (a string)")
    found = listing(config, loops, loop)
    if name not in {p["name"] for p in found}:
        what = f"for loop {loop} " if loop else ""
        names = ", ".join(p["name"] for p in found) or "none"
        raise ValueError(f"{name!r} is not a proposal {what}beside {Path(config).name} "
                         f"(listed: {names})")
    return Path(config).resolve().parent / name
