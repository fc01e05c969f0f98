"""Browsers on the web faceplate while the scan runs: 16 IM-SMC loops at 10 ms under ``smcrt
run`` (the configuration of ``bench/interfaces.py``, with ``interfaces.web``), then
``--clients`` real browser pages (headless Chromium through selenium, Debian's chromium and
chromium-driver) showing the overview with its live updates.

Phases (each ``--phase`` seconds): ``idle`` (no browser), ``browsers`` (the pages open, each
receiving its server-sent events, ``update_interval`` 1 s). Per phase, from the runtime's
control socket (``stats_reset`` at the start and at the end of the window): overruns,
skipped periods, watchdog trips, start-latency percentiles; the CPU share of the runtime's
two processes; the machine's busy share (all processes: the browsers run on the same
cores), steal time and load average; per page, the live updates
received in the window (a page that keeps updating gets about one a second). Pages are opened
``--per-browser`` to a Chromium (default 5: a browser keeps at most 6 connections to one
host, and each page holds one for its events).

Goals (reported, never asserted): overruns 0 in the browsers phase as in the idle one; every
page at least ``0.8 x phase`` updates.

    python bench/web.py [--clients 20] [--per-browser 5] [--phase 30] [--priority 0] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench._common import loadavg1, machine_facts  # noqa: E402
from bench.interfaces import (LOOPS, PASSWORD, PERIOD, USER, _cpu_seconds,  # noqa: E402
                              _cpu_ticks, _processes, _scan_figures, control, free_port,
                              stop_runtime, wait_until, write_config)


def _busy() -> tuple[int, int]:
    """(all, busy) CPU ticks of the machine since boot (/proc/stat: all but idle and iowait)."""
    f = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    return sum(f[:8]), sum(f[:8]) - f[3] - f[4]


def _web_config(d: Path, port: int, priority: int) -> Path:
    cfg = write_config(d, free_port(), free_port(), priority=priority)
    cfg.write_text(cfg.read_text() + f"  web: {{port: {port}, users_file: users}}\n")
    return cfg


def _open_pages(url: str, clients: int, per_browser: int) -> tuple[list, list]:
    """``clients`` pages of the overview, logged in, ``per_browser`` to a Chromium:
    (browsers, [(browser, window handle)])."""
    from selenium.webdriver.common.by import By

    from runtime.web.browser import chromium, find_chromium
    path, driver = find_chromium()
    if path is None or driver is None:
        raise SystemExit("bench/web.py needs chromium and chromium-driver "
                         "(bash .ci/browser-packages.sh)")
    browsers, pages = [], []
    while len(pages) < clients:
        b = chromium(path, driver, 1024, 700)
        browsers.append(b)
        b.get(url + "login")
        b.find_element(By.ID, "user").send_keys(USER)
        b.find_element(By.ID, "password").send_keys(PASSWORD)
        b.find_element(By.ID, "login-button").click()
        for k in range(min(per_browser, clients - len(pages))):
            if k:
                b.switch_to.new_window("tab")
                b.get(url)
            pages.append((b, b.current_window_handle))
    return browsers, pages


def _updates(pages) -> list[int]:
    out = []
    for b, handle in pages:
        b.switch_to.window(handle)
        # -1: the page has no state (not the faceplate: the login failed)
        out.append(int(b.execute_script(
            "return typeof state === 'undefined' ? -1 : state.updates")))
    return out


def run(args) -> dict:
    facts = machine_facts()
    with tempfile.TemporaryDirectory(prefix="bench-web-") as tmp:
        d = Path(tmp)
        (d / "ctl").mkdir(mode=0o700)
        port = free_port()
        cfg = _web_config(d, port, args.priority)
        url = f"http://127.0.0.1:{port}/"
        sock = d / "ctl" / "control.sock"
        log_path = d / "runtime.log"
        with open(log_path, "wb") as log:
            proc = subprocess.Popen([sys.executable, "-m", "runtime.cli.main", "run", str(cfg),
                                     "--status-every", "0"], cwd=ROOT,
                                    env=dict(os.environ, PYTHONUNBUFFERED="1"),
                                    stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                    stderr=log)
        phases, browsers = {}, []
        try:
            wait_until("control socket", lambda: control(sock, "status", 5.0), 120, proc,
                       log_path)
            time.sleep(1.0)
            for name in ("idle", "browsers"):
                pages = []
                if name == "browsers":
                    browsers, pages = _open_pages(url, args.clients, args.per_browser)
                    time.sleep(2.0)
                load0 = loadavg1()
                procs = _processes(proc.pid)
                cpu0 = {k: _cpu_seconds(pid) for k, pid in procs.items()}
                ticks0, busy0 = _cpu_ticks(), _busy()
                before = _updates(pages)
                trips = control(sock, "stats_reset")["watchdog_trips"]
                t0 = time.monotonic()
                time.sleep(args.phase)
                status = control(sock, "stats_reset")
                t1 = time.monotonic()
                after = _updates(pages)
                ticks1, busy1 = _cpu_ticks(), _busy()
                phases[name] = {
                    "seconds": t1 - t0, "pages": len(pages),
                    "updates_per_page": [a - b for a, b in zip(after, before)],
                    "scan": _scan_figures(status, trips),
                    "cpu_percent": {k: (_cpu_seconds(pid) - cpu0[k]) / (t1 - t0) * 100
                                    for k, pid in procs.items()},
                    "steal_percent": 100.0 * (ticks1[1] - ticks0[1])
                    / max(1, ticks1[0] - ticks0[0]),
                    "machine_busy_percent": 100.0 * (busy1[1] - busy0[1])
                    / max(1, busy1[0] - busy0[0]),
                    "loadavg1_start": load0, "loadavg1_end": loadavg1()}
                print(f"phase {name}: done", file=sys.stderr)
        finally:
            for b in browsers:
                try:
                    b.quit()
                except Exception:
                    pass
            stop_runtime(proc)
    ph = phases.get("browsers", {})
    goals = {"overruns_0": all(p["scan"]["overruns"] == 0 for p in phases.values()),
             "pages_keep_updating": bool(ph) and min(ph["updates_per_page"] or [0])
             >= 0.8 * args.phase}
    return {"benchmark": "web", "machine": facts, "loops": LOOPS, "period_ms": PERIOD * 1e3,
            "clients": args.clients, "phase_seconds": args.phase,
            "scan_priority": args.priority, "phases": phases,
            "goals": goals}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--clients", type=int, default=20)
    ap.add_argument("--per-browser", type=int, default=5)
    ap.add_argument("--phase", type=float, default=30.0)
    ap.add_argument("--priority", type=int, default=0,
                    help="run the scan SCHED_FIFO at this priority (scan.realtime; root)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    doc = run(args)
    if args.json:
        print(json.dumps(doc, indent=2))
        return 0
    for name, p in doc["phases"].items():
        s = p["scan"]
        ups = p["updates_per_page"]
        print(f"{name:9s} {p['seconds']:.0f} s, {p['pages']} page(s): {s}; cpu % "
              f"{ {k: round(v, 1) for k, v in p['cpu_percent'].items()} }; steal "
              f"{p['steal_percent']:.1f} %; machine busy {p['machine_busy_percent']:.0f} %; load {p['loadavg1_start']} -> {p['loadavg1_end']}"
              + (f"; updates per page min {min(ups)} max {max(ups)}" if ups else ""))
    print("goals:", doc["goals"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
