"""Benchmark: does an operator-interface client disturb the scan? (issue 12)

Runs ``smcrt run`` (a subprocess of the real CLI) on a generated configuration: 16 IM-SMC
loops at a 10 ms scan against the built-in simulated plant (paper eq 36, in-process ``sim``
driver on the monotonic clock), with OPC UA (a users file with one scrypt user, anonymous
sessions allowed), the Modbus view (both on free 127.0.0.1 ports) and the control socket in a
temporary directory. Every interface runs with its defaults otherwise.

Phases, in one run, in this order (each ``--phase`` seconds; the attackers of a phase start
``--ramp`` seconds before its window opens and stop after it closes):

* ``idle``: only the well-behaved clients;
* ``browse``: one anonymous client sends BrowseRequests of 10,000 NodesToBrowse (the address
  space's nodes, repeated), one after the other;
* ``passwords``: four clients (four processes) guessing passwords, alternately for the known
  user and for unknown ones, one connection per guess;
* ``halfopen``: 200 Modbus TCP connections, each sent 3 bytes of an MBAP header and then
  nothing; a connection the server closes is opened again;
* ``sessions``: one client opens and activates 999 anonymous sessions on one connection, then
  drops the connection; again until the phase ends (last of the single attacks: on a server
  that never expires orphaned sessions it locks every later client out);
* ``all``: every attacker above at once.

Throughout, two well-behaved clients (their own processes) read every 100 ms: an OPC UA
client (anonymous session, ``tic0.PV``) and a Modbus TCP client (FC3, the header and loop 0);
each read's latency is recorded. At the end of every phase a fresh OPC UA client connects,
opens a session and reads (and a fresh Modbus connection reads): a refusal is a lockout.

The scan's figures per phase come from the runtime itself, through the control socket:
``stats_reset`` at the window's start and at its end returns the task statistics of exactly
the scans in between (start latency and execution time p50/p99/p99.9/max, overruns, skipped
periods) and starts them afresh. Per phase, the CPU share of the runtime's two processes and
the machine's steal time (the hypervisor running another guest while this one had work:
/proc/stat; on a shared virtual machine it, not the load average, decides whether a phase's
latencies say anything about the runtime). The 1-minute load average is read at each phase's start and
end (other jobs may share the machine).

``status_cost`` (in this process, before the run): what serving one control-socket ``status``
costs the scan thread with full 65536-sample rings and 16 loops, ``Executive.status()``
(percentiles sorted in the scan thread, as before issue 12) against
``Executive.status_capture()`` (ring copies only, what the scan thread does now), and how
long a thread that sleeps 1 ms at a time is held while another thread computes the
percentiles with numpy (``summarize_status``) or with Python's ``sorted`` (the previous code).

Goals (reported, never asserted): start-latency p99 in every attack phase <= 1.2x the idle
phase's; no more overruns (and watchdog trips) in an attack phase than in the idle phase, the
same length; no lockout (the fresh client of every phase connects and reads within 10 s);
the well-behaved clients' read p99 <= 50 ms in every phase, with no failed read. The machine's
other jobs move every figure: judge a phase against the idle phase of the same run, beside
its load.

``--priority N`` runs the scan SCHED_FIFO at N, as a plant deployment does (docs/deploy.md):
the interface process and the attackers keep normal scheduling, so what remains of a client's
effect is what the two processes still share (CPU caches, memory bandwidth, the kernel), not
the CPU time the scheduler gives to whichever process is runnable.

``--scan-cpus 1`` pins the scan to CPU 1 (``scan.realtime.cpus``); the interface process then
runs on the other CPUs (docs/operator-interfaces.md), and so do the bench's clients, which
stand for clients on other machines (their own CPU time is not the plant PC's).

    python bench/interfaces.py [--phase 5] [--ramp 1] [--priority 60] [--scan-cpus 1] [--json]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import hashlib
import json
import math
import os
import random
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")     # see bench/scan.py

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench._common import loadavg1, machine_facts, percentile  # noqa: E402

LOOPS = 16
PERIOD = 0.01
USER, PASSWORD = "op1", "correct horse battery staple"
NAMESPACE = "urn:smc-runtime"
BROWSE_NODES = 10_000
SESSIONS = 999
GUESSERS = 4
HALF_OPEN = 200
READ_INTERVAL = 0.1
READ_TIMEOUT = 10.0
GOAL_P99_RATIO = 1.2
GOAL_READ_P99_MS = 50.0

ATTACKS = {"idle": [], "browse": [("browse", 1)], "passwords": [("passwords", GUESSERS)],
           "halfopen": [("halfopen", 1)], "sessions": [("sessions", 1)]}
ATTACKS["all"] = [a for p in ("browse", "passwords", "halfopen", "sessions") for a in ATTACKS[p]]
PHASES = list(ATTACKS)


# ------------------------------------------------------------------------------ the runtime
def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def write_config(d: Path, opcua_port: int, modbus_port: int, loops: int = LOOPS,
                 priority: int = 0, cpus: list[int] | None = None) -> Path:
    """The configuration ``smcrt run`` gets: ``loops`` IM-SMC loops on eq 36 plants;
    ``priority`` > 0: the scan runs SCHED_FIFO at it (``scan.realtime``, required); ``cpus``:
    the scan pinned to them."""
    rt = ([f"priority: {priority}"] if priority else []) + ([f"cpus: {cpus}"] if cpus else [])
    from runtime.opcua_server import PasswordFile
    PasswordFile.set_entry(d / "users", USER, PASSWORD)           # scrypt, mode 0600
    chans = "".join(f"      - {{plant: eq36, actuator: u{i}, sensor: y{i}}}\n"
                    for i in range(loops))
    ins = "".join(f"      - {{name: y{i}}}\n" for i in range(loops))
    outs = "".join(f"      - {{name: u{i}, safe_value: 0.0}}\n" for i in range(loops))
    lps = "".join(
        f"  tic{i}: {{law: imsmc, model: {{kind: foptd, gain: 1.0, tau: 1.3, dead_time: 5.68}}, "
        f"tuning: auto, pv: y{i}, op: u{i}, op_low: -2.0, op_high: 3.0, initial_mode: auto, "
        f"initial_sp: {0.01 * i:.2f}}}\n" for i in range(loops))
    text = (f"description: bench/interfaces.py, {loops} loops at {PERIOD * 1e3:g} ms\n"
            f"scan:\n  period: {PERIOD}\n"
            + (f"  realtime: {{{', '.join(rt)}, required: true}}\n" if rt else "")
            + f"drivers:\n  plant:\n    kind: sim\n    channels:\n{chans}"
            f"    inputs:\n{ins}    outputs:\n{outs}"
            f"loops:\n{lps}"
            f"interfaces:\n"
            f"  control_socket: {{path: ctl/control.sock}}\n"
            f"  opcua: {{port: {opcua_port}, users_file: users}}\n"
            f"  modbus_view: {{port: {modbus_port}}}\n")
    path = d / "bench.yaml"
    path.write_text(text)
    return path


def control(sock: Path, op: str, timeout: float = 30.0) -> dict:
    from runtime.control_client import request
    reply = request(sock, {"op": op}, timeout=timeout)
    if not reply.get("ok"):
        raise RuntimeError(f"control socket {op}: {reply}")
    return reply["status"]


def stop_runtime(proc: subprocess.Popen, timeout: float = 60.0) -> None:
    """SIGINT (a clean stop of ``smcrt run``), SIGKILL after ``timeout`` s."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def wait_until(what: str, fn, timeout: float, proc: subprocess.Popen, log_path: Path):
    t_end = time.monotonic() + timeout
    err = None
    while time.monotonic() < t_end:
        if proc.poll() is not None:
            raise RuntimeError(f"smcrt run exited ({proc.returncode}) before {what}:\n"
                               + log_path.read_text()[-3000:])
        try:
            return fn()
        except Exception as exc:           # not up yet
            err = exc
            time.sleep(0.2)
    raise TimeoutError(f"{what} not ready within {timeout} s: {err}")


# ------------------------------------------------------------------------------ clients
class Worker:
    """A client in its own process: ``python bench/interfaces.py --role ROLE ...``; it
    creates ``OUT.ready`` once its work has begun, runs until SIGTERM and then writes its
    result (JSON) to its output file ``OUT``."""

    #: CPUs the clients run on (``--scan-cpus``: the others; ``None``: every CPU)
    cpus: set[int] | None = None

    def __init__(self, role: str, d: Path, n: int, args: list[str], nice: int = 0):
        self.role, self.out = role, d / f"{role}-{n}-{time.monotonic_ns()}.json"
        cpus = Worker.cpus

        def setup() -> None:
            if nice:
                os.nice(nice)
            if cpus:
                os.sched_setaffinity(0, cpus)

        with open(d / f"{role}-{n}.log", "ab") as log:
            self.proc = subprocess.Popen([sys.executable, str(Path(__file__).resolve()),
                                          "--role", role, "--out", str(self.out), *args],
                                         cwd=ROOT, stdin=subprocess.DEVNULL, stderr=log,
                                         preexec_fn=setup if nice or cpus else None)

    def wait_ready(self, timeout: float = 120.0) -> bool:
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end and self.proc.poll() is None:
            if Path(f"{self.out}.ready").exists():
                return True
            time.sleep(0.05)
        return False

    def stop(self, timeout: float = 60.0) -> dict:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            return {"error": f"did not stop within {timeout} s after SIGTERM"}
        try:
            return json.loads(self.out.read_text())
        except (OSError, ValueError) as exc:
            return {"error": f"no result (exit {self.proc.returncode}): {exc}"}


_READY: Path | None = None


def ready() -> None:
    """Tell the bench that this worker's attack (or reading) has begun."""
    if _READY is not None and not _READY.exists():
        _READY.touch()


def _stop_event() -> asyncio.Event:
    ev = asyncio.Event()
    asyncio.get_running_loop().add_signal_handler(signal.SIGTERM, ev.set)
    return ev


async def _sleep_or_stop(stop: asyncio.Event, seconds: float) -> None:
    try:
        await asyncio.wait_for(stop.wait(), max(0.0, seconds))
    except (asyncio.TimeoutError, TimeoutError):
        pass


def _err(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"[:200]


async def _unless_stopped(stop: asyncio.Event, coro):
    """Await ``coro`` unless ``stop`` is set first (then it is cancelled: ``(False, None)``)."""
    task = asyncio.ensure_future(coro)
    waiter = asyncio.ensure_future(stop.wait())
    await asyncio.wait([task, waiter], return_when=asyncio.FIRST_COMPLETED)
    waiter.cancel()
    if task.done():
        return True, task.result()
    task.cancel()
    return False, None


async def _read_every(stop: asyncio.Event, connection) -> dict:
    """A well-behaved client: ``async with connection() as read``, then ``await read()`` every
    100 ms, each read's latency recorded; after an error, connect again."""
    samples = []      # [start (monotonic s), latency s or None, error or "in flight" at stop]
    while not stop.is_set():
        try:
            async with connection() as read:
                ready()
                nxt = time.monotonic()
                while not stop.is_set():
                    t0 = time.monotonic()
                    try:
                        done, _ = await _unless_stopped(stop, asyncio.wait_for(read(),
                                                                               READ_TIMEOUT))
                    except Exception as exc:
                        samples.append([t0, None, _err(exc)])
                        raise
                    samples.append([t0, time.monotonic() - t0, None if done else "in flight"])
                    nxt += READ_INTERVAL
                    await _sleep_or_stop(stop, nxt - time.monotonic())
        except Exception as exc:
            if not samples or samples[-1][2] is None:
                samples.append([time.monotonic(), None, _err(exc)])
            await _sleep_or_stop(stop, READ_INTERVAL)
    return {"samples": samples}


@contextlib.asynccontextmanager
async def _opcua_session(url: str):
    """An anonymous session; ``read()`` reads ``tic0.PV``."""
    from asyncua import Client, ua
    client = Client(url, timeout=READ_TIMEOUT)
    await client.connect()
    try:
        idx = await client.get_namespace_index(NAMESPACE)
        yield client.get_node(ua.NodeId("tic0.PV", idx)).read_data_value
    finally:
        try:
            await asyncio.wait_for(client.disconnect(), 5.0)
        except Exception:
            client.disconnect_socket()


def _fc3(tid: int, start: int, count: int, unit: int = 1) -> bytes:
    return struct.pack(">HHHBBHH", tid, 0, 6, unit, 3, start, count)


async def _modbus_read(reader, writer, tid: int, start: int, count: int) -> bytes:
    writer.write(_fc3(tid, start, count))
    await writer.drain()
    head = await reader.readexactly(7)
    rtid, _proto, length, _unit = struct.unpack(">HHHB", head)
    body = await reader.readexactly(length - 1)
    if rtid != tid or body[0] != 3:
        raise ValueError(f"reply tid {rtid} function {body[0]:#04x} to tid {tid} FC3")
    return body


@contextlib.asynccontextmanager
async def _modbus_connection(host: str, port: int):
    """A Modbus TCP connection; ``read()`` is FC3 of the header and of loop 0."""
    reader, writer = await asyncio.wait_for(asyncio.open_connection(host, port), READ_TIMEOUT)
    tid = 0

    async def read():
        nonlocal tid
        tid = (tid + 2) & 0xFFFF
        await _modbus_read(reader, writer, tid, 0, 14)
        await _modbus_read(reader, writer, tid + 1, 100, 22)
    try:
        yield read
    finally:
        writer.close()


async def role_opcua_reader(url: str, stop: asyncio.Event) -> dict:
    return await _read_every(stop, lambda: _opcua_session(url))


async def role_modbus_reader(host: str, port: int, stop: asyncio.Event) -> dict:
    return await _read_every(stop, lambda: _modbus_connection(host, port))


def _browse_params(nodes, direction, reference):
    from asyncua import ua
    descs = []
    for n in nodes:
        d = ua.BrowseDescription()
        d.NodeId = n
        d.BrowseDirection = direction
        d.ReferenceTypeId = ua.NodeId(reference)
        d.IncludeSubtypes = True
        d.NodeClassMask = 0
        d.ResultMask = 63
        descs.append(d)
    params = ua.BrowseParameters()
    params.View = ua.ViewDescription()
    params.RequestedMaxReferencesPerNode = 0
    params.NodesToBrowse = descs
    return params


async def role_browse(url: str, stop: asyncio.Event) -> dict:
    """BrowseRequests of 10,000 NodesToBrowse (the address space's nodes found from the root,
    breadth first, repeated to 10,000), one after the other; a refused connection is
    recorded and tried again a second later."""
    from asyncua import Client, ua
    rounds = []                    # [seconds, references, error]
    seen: list = []
    while not stop.is_set():
        client = Client(url, timeout=300.0)
        try:
            await client.connect()
            seen = [client.nodes.root.nodeid]
            known, frontier = {seen[0].to_string()}, list(seen)
            while frontier and len(seen) < BROWSE_NODES:
                results = await client.uaclient.browse(_browse_params(
                    frontier, ua.BrowseDirection.Forward, ua.ObjectIds.HierarchicalReferences))
                frontier = []
                for r in results:
                    for ref in r.References or ():
                        nid = ref.NodeId
                        if nid.to_string() not in known:
                            known.add(nid.to_string())
                            seen.append(nid)
                            frontier.append(nid)
            params = _browse_params([seen[i % len(seen)] for i in range(BROWSE_NODES)],
                                    ua.BrowseDirection.Both, ua.ObjectIds.References)
            ready()
            while not stop.is_set():
                t0 = time.monotonic()
                done, results = await _unless_stopped(stop, client.uaclient.browse(params))
                if not done:
                    rounds.append([time.monotonic() - t0, 0, "unanswered when the phase ended"])
                    break
                rounds.append([time.monotonic() - t0,
                               sum(len(r.References or ()) for r in results), None])
        except Exception as exc:
            rounds.append([0.0, 0, _err(exc)])
            ready()                 # attacking, if only by trying to connect
            await _sleep_or_stop(stop, 1.0)
        finally:
            client.disconnect_socket()
    return {"nodes_in_address_space": len(seen), "rounds": rounds}


async def role_sessions(url: str, stop: asyncio.Event) -> dict:
    """999 anonymous sessions created and activated on one connection, which is then
    dropped without closing them; repeated until stopped."""
    from asyncua import Client, ua
    rounds = []                    # {created, activated, error, seconds}
    while not stop.is_set():
        client = Client(url, timeout=10.0)
        r = {"created": 0, "activated": 0, "error": None}
        t0 = time.monotonic()
        try:
            await client.connect_socket()
            await client.send_hello()
            await client.open_secure_channel()
            eps = await client.get_endpoints()
            anon = next(t.PolicyId for e in eps for t in e.UserIdentityTokens
                        if t.TokenType == ua.UserTokenType.Anonymous)
            ready()
            for i in range(SESSIONS):
                if stop.is_set():
                    break
                cp = ua.CreateSessionParameters()
                cp.ClientDescription = ua.ApplicationDescription()
                cp.ClientDescription.ApplicationUri = "urn:bench:sessions"
                cp.ClientDescription.ApplicationType = ua.ApplicationType.Client
                cp.ClientNonce = os.urandom(32)
                cp.EndpointUrl = url
                cp.SessionName = f"bench session {i}"
                cp.RequestedSessionTimeout = 3_600_000
                cp.MaxResponseMessageSize = 0
                await client.uaclient.create_session(cp)
                r["created"] += 1
                ap = ua.ActivateSessionParameters()
                ap.LocaleIds = ["en"]
                ap.UserIdentityToken = ua.AnonymousIdentityToken(PolicyId=anon)
                await client.uaclient.activate_session(ap)
                r["activated"] += 1
        except Exception as exc:
            r["error"] = _err(exc)
        finally:
            client.disconnect_socket()          # dropped: no CloseSession
        r["seconds"] = time.monotonic() - t0
        rounds.append(r)
        await _sleep_or_stop(stop, 0.5)
    return {"rounds": rounds}


async def role_passwords(url: str, stop: asyncio.Event) -> dict:
    """Guess passwords, one connection per guess, alternately for the known user and for an
    unknown one; the time of each refused login by kind."""
    from asyncua import Client
    rnd = random.Random(os.getpid())
    out = {"known": [], "unknown": [], "accepted": 0, "errors": {}}
    n = 0
    ready()
    while not stop.is_set():
        known = n % 2 == 0
        n += 1
        client = Client(url, timeout=10.0)
        client.set_user(USER if known else f"guess{rnd.randrange(10 ** 6)}")
        client.set_password(f"wrong{rnd.randrange(10 ** 9)}")
        t0 = time.monotonic()
        try:
            await client.connect()
            out["accepted"] += 1
            await client.disconnect()
        except Exception as exc:
            dt = time.monotonic() - t0
            kind = type(exc).__name__
            out["errors"][kind] = out["errors"].get(kind, 0) + 1
            out["known" if known else "unknown"].append(dt)
            client.disconnect_socket()
    return out


async def role_halfopen(host: str, port: int, stop: asyncio.Event) -> dict:
    """Hold 200 Modbus connections open, each sent 3 bytes of an MBAP header; reopen those
    the server closes."""
    conns: dict[int, tuple] = {}
    out = {"opened": 0, "closed_by_server": 0, "refused": 0, "max_held": 0}

    async def opener(i):
        try:
            reader, writer = await asyncio.wait_for(asyncio.open_connection(host, port), 10.0)
            writer.write(b"\x00\x01\x00")
            await writer.drain()
            conns[i] = (reader, writer)
            out["opened"] += 1
        except Exception:
            out["refused"] += 1

    while not stop.is_set():
        await asyncio.gather(*(opener(i) for i in range(HALF_OPEN) if i not in conns))
        out["max_held"] = max(out["max_held"], len(conns))
        ready()
        await _sleep_or_stop(stop, 0.5)
        for i, (reader, writer) in list(conns.items()):
            if reader.at_eof() or writer.is_closing():
                out["closed_by_server"] += 1
                writer.close()
                del conns[i]
    for _reader, writer in conns.values():
        writer.close()
    return out


async def probe(url: str, host: str, port: int) -> dict:
    """A fresh OPC UA session with one read, and a fresh Modbus connection with one read,
    each within 10 s: refused or timed out = locked out."""
    async def one(connection):
        t0 = time.monotonic()

        async def connect_and_read():
            async with connection() as read:
                await read()
        try:
            await asyncio.wait_for(connect_and_read(), READ_TIMEOUT)
            return {"ok": True, "seconds": time.monotonic() - t0}
        except Exception as exc:
            return {"ok": False, "seconds": time.monotonic() - t0, "error": _err(exc)}
    return {"opcua": await one(lambda: _opcua_session(url)),
            "modbus": await one(lambda: _modbus_connection(host, port))}


ROLES = {"opcua_reader": "url", "modbus_reader": "modbus", "browse": "url",
         "sessions": "url", "passwords": "url", "halfopen": "modbus"}


def run_role(args) -> int:
    global _READY
    _READY = Path(f"{args.out}.ready")

    async def main():
        stop = _stop_event()
        fn = globals()[f"role_{args.role}"]
        if ROLES[args.role] == "url":
            result = await fn(args.url, stop)
        else:
            result = await fn("127.0.0.1", args.modbus_port, stop)
        Path(args.out).write_text(json.dumps(result))
    import logging
    logging.basicConfig(level=logging.ERROR)
    asyncio.run(main())
    return 0


# ------------------------------------------------------------------------------ status cost
def status_cost(repeat: int = 20) -> dict:
    """The scan thread's cost of one control-socket status, before and after issue 12."""
    from bench.scan import build
    from runtime.clock import VirtualClock
    from runtime.scan import summarize_status

    ex, _timed, drv = build(LOOPS, PERIOD, VirtualClock(), plant="fast")
    try:
        for _ in range(3):
            ex.scan_once()
        rnd = random.Random(1)
        for st in ex.stats.values():
            for _ in range(len(st.latency_ns._a)):
                st.latency_ns.push(rnd.randrange(0, 2_000_000))
                st.exec_ns.push(rnd.randrange(100_000, 3_000_000))

        def timed(fn):
            ts = []
            for _ in range(repeat):
                t0 = time.perf_counter_ns()
                fn()
                ts.append((time.perf_counter_ns() - t0) / 1e3)
            ts.sort()
            return {"median_us": percentile(ts, 50), "max_us": ts[-1]}

        before = timed(ex.status)
        after = timed(ex.status_capture)
        captured = ex.status_capture()

        blob = bytes(8 << 20)           # hashlib releases the GIL: busy, yet not holding

        def python_sorted():            # the percentiles as the scan thread computed them
            for t in captured["tasks"].values():
                for r in (t["stats"].latency, t["stats"].execution):
                    sorted(r.samples)

        held = {"numpy_summarize_status": _held_ms(lambda: summarize_status(captured), repeat),
                "python_sorted": _held_ms(python_sorted, repeat),
                "sha256_8MB": _held_ms(lambda: hashlib.sha256(blob), repeat),
                "sleep_10ms": _held_ms(lambda: time.sleep(0.01), repeat)}
    finally:
        drv.close()
    return {"loops": LOOPS, "ring_samples": len(ex.stats["main"].latency_ns),
            "scan_thread_status_before": before, "scan_thread_status_capture_after": after,
            "ratio_after_before_median": after["median_us"] / before["median_us"],
            "oversleep_of_a_1ms_sleeper_ms": held}


def _held_ms(work, repeat: int) -> dict:
    """How long a thread sleeping 1 ms at a time overslept while ``work`` ran in this thread:
    the worst oversleep during each of ``repeat`` calls, their median and maximum (ms). A
    ``work`` that holds the GIL shows as its duration; the OS's share shows in ``sha256_8MB``
    (this thread busy without the GIL) and ``sleep_10ms`` (this thread idle)."""
    stop = threading.Event()
    worst = [0.0]

    def sleeper():
        while not stop.is_set():
            t0 = time.perf_counter()
            time.sleep(0.001)
            worst[0] = max(worst[0], time.perf_counter() - t0 - 0.001)
    th = threading.Thread(target=sleeper, daemon=True)
    th.start()
    per_call = []
    try:
        for _ in range(repeat):
            time.sleep(0.005)
            worst[0] = 0.0
            work()
            time.sleep(0.002)               # a sleep that began inside ``work`` ends
            per_call.append(worst[0] * 1e3)
    finally:
        stop.set()
        th.join()
    per_call.sort()
    return {"median_ms": percentile(per_call, 50), "max_ms": per_call[-1]}


# ------------------------------------------------------------------------------ the run
_TICK = os.sysconf("SC_CLK_TCK")


def _cpu_seconds(pid: int) -> float:
    """User + system CPU time of process ``pid`` (all its threads), s; NaN once it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return math.nan
    return (int(fields[11]) + int(fields[12])) / _TICK       # utime, stime (proc(5))


def _cpu_ticks() -> tuple[int, int]:
    """(all, steal) CPU ticks of the machine since boot (/proc/stat, ``cpu`` line): steal is
    the time the hypervisor ran another guest while this one had work (proc(5))."""
    f = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    return sum(f[:8]), f[7]


def _processes(runtime_pid: int) -> dict[str, int]:
    """The runtime's processes: ``scan`` (``smcrt run``) and its child, ``interfaces``."""
    procs = {"scan": runtime_pid}
    children = []
    for task in Path(f"/proc/{runtime_pid}/task").glob("*"):   # the supervisor thread forks
        try:
            children += (task / "children").read_text().split()
        except OSError:
            pass
    for i, pid in enumerate(sorted(children, key=int)):
        procs["interfaces" if i == 0 else f"interfaces_{i}"] = int(pid)
    return procs


def _reads(samples: list, t0: float, t1: float) -> dict:
    """The reads that overlap the window ``[t0, t1)``: a read that blocked across the whole
    window counts there, with its full latency (one still in flight when the reader stopped,
    with the time it had waited)."""
    inside = [s for s in samples if s[0] < t1 and s[0] + (s[1] or 0.0) >= t0]
    lat = sorted(s[1] * 1e3 for s in inside if s[1] is not None)
    errors = [s[2] for s in inside if s[1] is None]
    return {"reads": len(lat), "failed": len(errors), "first_error": errors[0] if errors else None,
            "in_flight_at_stop": sum(1 for s in inside if s[1] is not None and s[2]),
            "p50_ms": percentile(lat, 50), "p99_ms": percentile(lat, 99),
            "max_ms": lat[-1] if lat else math.nan}


def _scan_figures(status: dict, trips_before: int) -> dict:
    m = status["tasks"]["main"]
    return {"scans": m["executions"], "overruns": m["overruns"],
            "skipped_periods": m["skipped_periods"],
            "watchdog_trips": status["watchdog_trips"] - trips_before,
            "start_latency_us": m["start_latency"], "execution_time_us": m["execution_time"]}


def _attack_summary(role: str, results: list[dict]) -> dict:
    if any("error" in r and len(r) == 1 for r in results):
        return {"worker_errors": [r["error"] for r in results if "error" in r]}
    if role == "browse":
        rounds = [x for r in results for x in r["rounds"]]
        ok = [x for x in rounds if x[2] is None]
        return {"requests": len(rounds), "answered": len(ok),
                "references_per_answer": ok[0][1] if ok else 0,
                "seconds_per_answer_max": max((x[0] for x in ok), default=math.nan),
                "first_error": next((x[2] for x in rounds if x[2]), None)}
    if role == "sessions":
        rounds = [x for r in results for x in r["rounds"]]
        return {"connections": len(rounds),
                "sessions_created": sum(x["created"] for x in rounds),
                "sessions_activated": sum(x["activated"] for x in rounds),
                "first_error": next((x["error"] for x in rounds if x["error"]), None)}
    if role == "passwords":
        known = sorted(x for r in results for x in r["known"])
        unknown = sorted(x for r in results for x in r["unknown"])
        errors: dict[str, int] = {}
        for r in results:
            for k, v in r["errors"].items():
                errors[k] = errors.get(k, 0) + v
        return {"clients": len(results), "guesses": len(known) + len(unknown),
                "accepted": sum(r["accepted"] for r in results), "errors": errors,
                "refusal_ms_known_user_p50": percentile(known, 50) * 1e3,
                "refusal_ms_unknown_user_p50": percentile(unknown, 50) * 1e3}
    if role == "halfopen":
        r = results[0]
        return dict(r)
    return {}


def run(args) -> dict:
    facts = machine_facts()
    cost = status_cost()
    with tempfile.TemporaryDirectory(prefix="bench-interfaces-") as tmp:
        d = Path(tmp)
        (d / "ctl").mkdir(mode=0o700)
        opcua_port, modbus_port = free_port(), free_port()
        cfg = write_config(d, opcua_port, modbus_port, priority=args.priority,
                           cpus=args.scan_cpus)
        if args.scan_cpus:
            from runtime.interface_process import child_cpus
            Worker.cpus = child_cpus(args.scan_cpus, range(os.cpu_count() or 1))
        url = f"opc.tcp://127.0.0.1:{opcua_port}/smc-runtime/"
        sock = d / "ctl" / "control.sock"
        log_path = d / "runtime.log"
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        with open(log_path, "wb") as log:
            proc = subprocess.Popen([sys.executable, "-m", "runtime.cli.main", "run", str(cfg),
                                     "--status-every", "0"], cwd=ROOT, env=env,
                                    stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                    stderr=log)
        wargs = ["--url", url, "--modbus-port", str(modbus_port)]
        phases = {}
        readers, workers = [], []
        try:
            wait_until("control socket", lambda: control(sock, "status", 5.0), 120, proc,
                       log_path)
            wait_until("OPC UA and Modbus view",
                       lambda: _ok_probe(asyncio.run(probe(url, "127.0.0.1", modbus_port))),
                       120, proc, log_path)
            readers = [Worker("opcua_reader", d, 0, wargs), Worker("modbus_reader", d, 0, wargs)]
            for w in readers:
                w.wait_ready()
            time.sleep(1.0)
            for name in args.phases:
                workers = [Worker(role, d, i, wargs, args.attacker_nice)
                           for role, count in ATTACKS[name] for i in range(count)]
                not_ready = [w.role for w in workers if not w.wait_ready()]
                time.sleep(args.ramp if workers else 0.0)
                load0 = loadavg1()
                procs = _processes(proc.pid)
                cpu0 = {k: _cpu_seconds(pid) for k, pid in procs.items()}
                ticks0 = _cpu_ticks()
                trips = control(sock, "stats_reset")["watchdog_trips"]
                t0 = time.monotonic()
                time.sleep(args.phase)
                status = control(sock, "stats_reset")
                t1 = time.monotonic()
                cpu = {k: (_cpu_seconds(pid) - cpu0[k]) / (t1 - t0) * 100
                       for k, pid in procs.items()}
                ticks1 = _cpu_ticks()
                steal = 100.0 * (ticks1[1] - ticks0[1]) / max(1, ticks1[0] - ticks0[0])
                load1 = loadavg1()
                lockout = asyncio.run(probe(url, "127.0.0.1", modbus_port))
                results: dict[str, list] = {}
                for w in workers:
                    results.setdefault(w.role, []).append(w.stop())
                workers = []
                phases[name] = {"seconds": t1 - t0, "attackers_not_ready": not_ready,
                                "loadavg1_start": load0,
                                "loadavg1_end": load1, "scan": _scan_figures(status, trips),
                                "cpu_percent": cpu, "steal_percent": steal,
                                "window": [t0, t1], "probe": lockout,
                                "attacks": {r: _attack_summary(r, v) for r, v in results.items()}}
                print(f"phase {name}: done", file=sys.stderr)
        finally:
            for w in workers:                  # a phase that failed half-way
                w.stop()
            reader_results = [w.stop() for w in readers]
            stop_runtime(proc)
        runtime_log = log_path.read_text(errors="replace")
    errors = [ln[:300] for ln in runtime_log.splitlines() if " ERROR " in ln]
    for name, ph in phases.items():
        t0, t1 = ph.pop("window")
        ph["reads"] = {w.role: _reads(r.get("samples", []), t0, t1)
                       for w, r in zip(readers, reader_results)}
    return {"benchmark": "interfaces", "machine": facts, "loops": LOOPS,
            "period_ms": PERIOD * 1e3, "phase_seconds": args.phase, "ramp_seconds": args.ramp,
            "scan_priority": args.priority, "attacker_nice": args.attacker_nice,
            "scan_cpus": args.scan_cpus, "client_cpus": sorted(Worker.cpus or ()),
            "status_cost": cost, "phases": phases,
            "runtime": {"exit_code": proc.returncode,
                        "overrun_log_lines": runtime_log.count("overrun at scan"),
                        "error_lines": len(errors), "first_error_lines": errors[:5]},
            **_goals(phases)}


def _ok_probe(res: dict) -> dict:
    if not (res["opcua"]["ok"] and res["modbus"]["ok"]):
        raise ConnectionError(str(res))
    return res


def _goals(phases: dict) -> dict:
    idle = phases.get("idle")
    if idle is None:
        return {"ratios": {}, "goals": {}}
    i99 = idle["scan"]["start_latency_us"]["p99_us"]
    imax = idle["scan"]["start_latency_us"]["max_us"]
    ratios = {n: {"p99": ph["scan"]["start_latency_us"]["p99_us"] / i99 if i99 else math.nan,
                  "max": ph["scan"]["start_latency_us"]["max_us"] / imax if imax else math.nan}
              for n, ph in phases.items() if n != "idle"}
    attacks = [ph for n, ph in phases.items() if n != "idle"]
    worst_p99 = max((r["p99"] for r in ratios.values()), default=math.nan)
    reads = [r for ph in phases.values() for r in ph["reads"].values()]
    worst_read = max((r["p99_ms"] for r in reads), default=math.nan)
    goals = {
        "p99_under_attack_le_1.2x_idle": {"worst_ratio": worst_p99,
                                          "met": worst_p99 <= GOAL_P99_RATIO},
        "no_overrun_attributable_to_a_client": {
            "idle_overruns": idle["scan"]["overruns"],
            "worst_attack_overruns": max((p["scan"]["overruns"] for p in attacks), default=0),
            "watchdog_trips_under_attack": sum(p["scan"]["watchdog_trips"] for p in attacks),
            "met": all(p["scan"]["overruns"] <= idle["scan"]["overruns"]
                       and p["scan"]["watchdog_trips"] <= idle["scan"]["watchdog_trips"]
                       for p in attacks)},
        "no_lockout": {"phases_locked_out": [n for n, p in phases.items()
                                             if not (p["probe"]["opcua"]["ok"]
                                                     and p["probe"]["modbus"]["ok"])],
                       "met": all(p["probe"]["opcua"]["ok"] and p["probe"]["modbus"]["ok"]
                                  for p in phases.values())},
        "well_behaved_read_p99_le_50ms": {
            "worst_p99_ms": worst_read, "failed_reads": sum(r["failed"] for r in reads),
            "met": worst_read <= GOAL_READ_P99_MS and all(r["failed"] == 0 for r in reads)
            and all(r["reads"] > 0 for r in reads)},
    }
    return {"ratios": ratios, "goals": goals}


def _table(res: dict) -> str:
    c = res["status_cost"]
    lines = [
        f"status served by the scan thread ({c['loops']} loops, rings of {c['ring_samples']}):"
        f" before (status) {c['scan_thread_status_before']['median_us']:.0f} us, after "
        f"(status_capture) {c['scan_thread_status_capture_after']['median_us']:.0f} us, ratio "
        f"{c['ratio_after_before_median']:.3f}; a 1 ms sleeper's oversleep median/max "
        + ", ".join(f"{k} {v['median_ms']:.1f}/{v['max_ms']:.1f} ms"
                    for k, v in c["oversleep_of_a_1ms_sleeper_ms"].items()),
        f"{res['loops']} loops at {res['period_ms']:g} ms, {res['phase_seconds']:g} s per phase, "
        + (f"scan SCHED_FIFO {res['scan_priority']}" if res["scan_priority"]
           else "scan at normal scheduling")
        + (f", scan on CPUs {res['scan_cpus']}, interfaces and clients on {res['client_cpus']}"
           if res.get("scan_cpus") else ""),
        "phase      load  scans overruns wd  lat p50   p99  p99.9    max us  p99/idle  "
        "opcua p99/max ms fail  modbus p99/max ms fail  lockout  cpu % (scan, interfaces)  "
        "steal %",
    ]
    for name, ph in res["phases"].items():
        s, lat = ph["scan"], ph["scan"]["start_latency_us"]
        ua_r, mb_r = ph["reads"].get("opcua_reader", {}), ph["reads"].get("modbus_reader", {})
        ratio = res["ratios"].get(name, {}).get("p99", 1.0)
        locked = [k for k, v in ph["probe"].items() if not v["ok"]]
        lines.append(
            f"{name:9s} {ph['loadavg1_end']:5.2f} {s['scans']:6d} {s['overruns']:8d} "
            f"{s['watchdog_trips']:2d} "
            f"{lat['p50_us']:8.1f} {lat['p99_us']:6.0f} {lat['p99_9_us']:6.0f} "
            f"{lat['max_us']:9.0f} {ratio:9.2f}  "
            f"{ua_r.get('p99_ms', math.nan):8.1f}/{ua_r.get('max_ms', math.nan):7.1f} "
            f"{ua_r.get('failed', 0):4d}  {mb_r.get('p99_ms', math.nan):8.1f}/"
            f"{mb_r.get('max_ms', math.nan):7.1f} {mb_r.get('failed', 0):4d}  "
            f"{','.join(locked) or 'no':7s}  "
            + ", ".join(f"{v:.0f}" for v in ph.get("cpu_percent", {}).values())
            + f"  {ph.get('steal_percent', math.nan):.0f}")
    for name, ph in res["phases"].items():
        for role, a in ph["attacks"].items():
            lines.append(f"  {name}/{role}: " + json.dumps(a, default=str))
    for g, v in res["goals"].items():
        lines.append(f"goal {g}: {'met' if v['met'] else 'NOT met'} "
                     + json.dumps({k: x for k, x in v.items() if k != 'met'}))
    return "\n".join(lines)


def _finite(obj):
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_finite(v) for v in obj]
    return obj


def _cpu_list(text: str) -> list[int]:
    try:
        cpus = sorted({int(c) for c in text.split(",") if c.strip()})
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected CPU numbers like 1 or 0,1, got {text!r}")
    if not cpus or min(cpus) < 0 or not set(cpus) <= os.sched_getaffinity(0):
        raise argparse.ArgumentTypeError(f"CPUs {text!r} are not all usable here "
                                         f"({sorted(os.sched_getaffinity(0))})")
    return cpus


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--phase", type=float, default=5.0, help="seconds per phase (default 5)")
    p.add_argument("--ramp", type=float, default=1.0,
                   help="seconds the attackers run before a phase's window opens (default 1)")
    p.add_argument("--json", action="store_true", help="print every figure as JSON")
    p.add_argument("--priority", type=int, default=0,
                   help="run the scan SCHED_FIFO at this priority (scan.realtime, as deployed: "
                        "docs/deploy.md; needs root or LimitRTPRIO); default 0: normal "
                        "scheduling")
    p.add_argument("--phases", default=",".join(PHASES),
                   help=f"comma-separated phases to run, in this order (default {','.join(PHASES)};"
                        " the goals need idle)")
    p.add_argument("--attacker-nice", type=int, default=0,
                   help="run the attackers at this nice value (default 0: the same as the "
                        "runtime and the well-behaved clients); a diagnostic: on a plant the "
                        "attackers' CPU is on other machines")
    p.add_argument("--scan-cpus", type=_cpu_list, default=None, metavar="LIST",
                   help="pin the scan to these CPUs (e.g. 1 or 0,1); the interface process "
                        "and the clients run on the others")
    p.add_argument("--role", choices=sorted(ROLES), help=argparse.SUPPRESS)
    p.add_argument("--out", help=argparse.SUPPRESS)
    p.add_argument("--url", help=argparse.SUPPRESS)
    p.add_argument("--modbus-port", type=int, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.role:
        return run_role(args)
    if not args.phase > 0 or args.ramp < 0:
        p.error("--phase must be > 0 and --ramp >= 0")
    args.phases = [x.strip() for x in args.phases.split(",") if x.strip()]
    unknown = [x for x in args.phases if x not in ATTACKS]
    if unknown or not args.phases:
        p.error(f"--phases: unknown {unknown}; choose from {', '.join(PHASES)}")
    if not 0 <= args.attacker_nice <= 19:
        p.error("--attacker-nice must be in 0..19")
    if not 0 <= args.priority <= 99:
        p.error("--priority must be in 0..99")
    res = run(args)
    if args.json:
        print(json.dumps(_finite(res), indent=2))
    else:
        print(_table(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
