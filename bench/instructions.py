"""Instructions per lockstep scan, counted by valgrind: a figure the machine's load does not move.

On this shared 2-core machine the wall and CPU time of a scan move by 2x from one run to the
next with the other jobs' load, which hides a change of a few per cent. The number of machine
instructions a scan executes does not depend on the load: this bench runs the scan under
``valgrind --tool=cachegrind --cache-sim=no`` twice, for ``--scans`` and ``3 x --scans``
scans, and reports ``(I(3n) - I(n)) / 2n`` (the start-up, imports and the build cancel out).
Runs repeat within about +-0.5 % (``PYTHONHASHSEED=0``; object addresses still vary).

Rigs (``--rig``):

* ``sil``: ``bench/sil.py``'s in-process set-up (case 4.1, IM-SMC, Ts = 0.1 s, the simulated
  plant of ``sim_plant`` behind :class:`~sim_plant.driver.SimDriver`; ``--scans`` of 1,000 by
  default);
* ``loops``: ``bench/scan.py``'s rig of ``--loops`` IM-SMC loops on plain-float plants
  (:class:`bench.scan.FastPlantDevice`), the per-loop cost: run it for 1 and for 100 loops,
  the marginal cost per loop is the difference over 99.

Instructions are not time (a cache miss costs many), so quote them beside CPU figures, never
instead of them. Needs ``valgrind`` (Debian package ``valgrind``); about 20 s per count.

    .venv/bin/python bench/instructions.py [--rig sil|loops] [--loops 100] [--scans N] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

_CHILD = {
    # seconds of simulated time at Ts = 0.1 s: scans / 10
    "sil": ("from bench.sil import in_process\n"
            "in_process({scans} / 10)\n"),
    "loops": ("from bench.scan import build\n"
              "from runtime.clock import VirtualClock\n"
              "ex, _, _ = build({loops}, 0.1, VirtualClock(), 'fast')\n"
              "ex.run(scans=10 + {scans}, open_drivers=False, report=False)\n"),
}


def count(rig: str, scans: int, loops: int) -> int:
    """Instructions of one child process running ``scans`` scans of ``rig`` (with start-up)."""
    code = ("import os, sys\nos.environ.setdefault('OPENBLAS_NUM_THREADS', '1')\n"
            f"sys.path.insert(0, {str(ROOT)!r})\n" + _CHILD[rig].format(scans=scans, loops=loops))
    env = {**os.environ, "PYTHONHASHSEED": "0", "OPENBLAS_NUM_THREADS": "1"}
    res = subprocess.run(["valgrind", "--tool=cachegrind", "--cache-sim=no",
                          "--cachegrind-out-file=/dev/null", sys.executable, "-c", code],
                         capture_output=True, text=True, env=env, cwd=ROOT, check=False)
    m = re.search(r"I\s+refs:\s+([\d,]+)", res.stderr)
    if res.returncode != 0 or m is None:
        raise RuntimeError(f"valgrind run failed (rc {res.returncode}): {res.stderr[-500:]}")
    return int(m.group(1).replace(",", ""))


def per_scan(rig: str, scans: int, loops: int) -> float:
    """Instructions per scan: the difference of a run of ``3 * scans`` and one of ``scans``."""
    return (count(rig, 3 * scans, loops) - count(rig, scans, loops)) / (2 * scans)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rig", choices=sorted(_CHILD), default="sil")
    ap.add_argument("--loops", type=int, default=100, help="loops of the 'loops' rig (default 100)")
    ap.add_argument("--scans", type=int, default=None,
                    help="scans of the shorter run (default 1000 for sil, 200 for loops)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.loops < 1:
        ap.error("--loops must be >= 1")
    scans = args.scans or (1000 if args.rig == "sil" else 200)
    if scans < 1:
        ap.error("--scans must be >= 1")
    if shutil.which("valgrind") is None:
        ap.error("valgrind is not installed (Debian package valgrind; .ci/bench-packages.sh)")
    loops = args.loops if args.rig == "loops" else 1
    out = {"rig": args.rig, "loops": loops, "scans": [scans, 3 * scans],
           "instructions_per_scan": per_scan(args.rig, scans, loops)}
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        print(f"{args.rig} rig, {loops} loop(s): {out['instructions_per_scan']:,.0f} instructions "
              f"per scan ({scans} and {3 * scans} scans under cachegrind)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
