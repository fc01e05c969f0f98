"""The scan thread's cost of publishing a snapshot to the interface process, and its latency,
for the candidate mechanisms of issue 12 (docs/operator-interfaces.md says which was chosen).

The snapshot is :func:`runtime.interfaces.light_status` of a 16-loop executive
(``bench.scan.build``, after a few scans). Measured in this process, figures as ratios to the
baseline, taking that snapshot (the cost the scan pays anyway):

* encoding: ``json.dumps(...).encode()``, ``pickle.dumps(protocol 5)``, ``marshal.dumps``;
* hand-over of the encoded bytes, scan side only (non-blocking, a reader process draining):
  an ``AF_UNIX`` ``SOCK_SEQPACKET`` socket pair (``send``), a pipe (``os.write``), shared
  memory with a sequence lock (``multiprocessing.shared_memory``: sequence odd, length and
  bytes copied, sequence even);
* what the scan's end adds per publish for the web faceplate (``trend_row`` and the
  statistics samples since the previous publish, ``ScanEnd._samples``);
* latency from the send to the reader's receipt (``time.monotonic_ns`` in both processes:
  CLOCK_MONOTONIC is system-wide): the socket and the pipe wake a blocked reader; shared
  memory has no wake-up, its reader polls (here every 1 ms), so its latency is the poll.

Best of ``--rounds`` rounds per figure (noise only adds time); latency as median and p99 of
``--messages`` sends 2 ms apart.

    python bench/ipc.py [--rounds 5] [--messages 500] [--extras-only] [--json]
"""

from __future__ import annotations

import argparse
import json
import marshal
import multiprocessing as mp
import os
import pickle
import socket
import struct
import sys
import time
from multiprocessing import shared_memory
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench._common import loadavg1, machine_facts, percentile  # noqa: E402

LOOPS = 16
SHM_SIZE = 1 << 20
POLL_S = 0.001
SAMPLES_PER_PUBLISH = 50


def _executive():
    from bench.scan import build
    from runtime.clock import VirtualClock

    ex, _timed, _drv = build(LOOPS, 0.01, VirtualClock())
    for _ in range(20):
        ex.scan_once()
    return ex


def _snapshot_source():
    from runtime.interfaces import light_status

    ex = _executive()
    return lambda: light_status(ex, 0.2)


def _publish_extras(rounds: int, n: int = 2000) -> dict:
    """What the scan's end adds to each publish for the web faceplate: the trend row
    (``trend_row``) and the statistics samples since the previous publish
    (``ScanEnd._samples``), with ``SAMPLES_PER_PUBLISH`` new samples in each ring (a 10 ms scan
    publishing every 0.5 s). Median and p99 of ``n`` timed calls, best of ``rounds``."""
    from runtime.interface_channel import ScanEnd, trend_row
    from runtime.interfaces import light_status

    ex = _executive()
    end = ScanEnd(ex, 0.5, samples=True)
    snap = light_status(ex, 0.2)
    rings = [ex.scan_stats.latency_ns] + [st.exec_ns for st in ex.stats.values()]
    end._samples(ex)
    best = {"trend_row": [], "samples": []}
    for _ in range(rounds):
        rows, samples = [], []
        for _ in range(n):
            for r in rings:
                for v in range(SAMPLES_PER_PUBLISH):
                    r.push(v)
            t = time.perf_counter_ns()
            trend_row(snap)
            t1 = time.perf_counter_ns()
            end._samples(ex)
            t2 = time.perf_counter_ns()
            rows.append(t1 - t)
            samples.append(t2 - t1)
        for k, v in (("trend_row", rows), ("samples", samples)):
            v.sort()
            med = (percentile(v, 50) / 1e3, percentile(v, 99) / 1e3)
            if not best[k] or med[0] < best[k][0]:
                best[k] = med
    ex.remove_housekeeping(end)
    return {k: {"us_median": m, "us_p99": p} for k, (m, p) in best.items()}


def _best_ns(fn, n: int, rounds: int) -> float:
    best = float("inf")
    for _ in range(rounds):
        t = time.perf_counter_ns()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter_ns() - t) / n)
    return best


# ------------------------------------------------------------------------------ readers
def _socket_reader(fd: int, out) -> None:
    s = socket.socket(fileno=fd)
    stamps, buf = [], bytearray(SHM_SIZE)           # recv_into: no 1 MB allocation per call
    while True:
        n = s.recv_into(buf)
        if not n or buf[:n] == b"end":
            break
        stamps.append((struct.unpack_from("q", buf)[0], time.monotonic_ns()))
    out.send(stamps)


def _pipe_reader(fd: int, out) -> None:
    stamps, buf = [], b""
    while True:
        chunk = os.read(fd, SHM_SIZE)
        if not chunk:
            break
        buf += chunk
        while len(buf) >= 4:
            n, = struct.unpack_from("I", buf)
            if len(buf) < 4 + n:
                break
            msg, buf = buf[4:4 + n], buf[4 + n:]
            if msg == b"end":
                out.send(stamps)
                return
            stamps.append((struct.unpack_from("q", msg)[0], time.monotonic_ns()))
    out.send(stamps)


def _shm_reader(name: str, out) -> None:
    shm = shared_memory.SharedMemory(name=name)
    stamps, last = [], 0
    try:
        while True:
            seq, = struct.unpack_from("Q", shm.buf, 0)
            if seq != last and seq % 2 == 0:
                n, = struct.unpack_from("I", shm.buf, 8)
                msg = bytes(shm.buf[12:12 + n])
                if struct.unpack_from("Q", shm.buf, 0)[0] == seq:     # not torn
                    last = seq
                    if msg == b"end":
                        break
                    stamps.append((struct.unpack_from("q", msg)[0], time.monotonic_ns()))
            time.sleep(POLL_S)
    finally:
        shm.close()
    out.send(stamps)


# ------------------------------------------------------------------------------ writers
class _Socket:
    def __init__(self):
        self.a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self.args = (b.detach(),)
        self.reader = _socket_reader
        self.a.setblocking(False)

    def send(self, data: bytes) -> None:
        try:
            self.a.send(data)
        except BlockingIOError:
            pass

    def close(self):
        self.a.setblocking(True)
        self.a.send(b"end")
        self.a.close()


class _Pipe:
    def __init__(self):
        r, self.w = os.pipe()
        os.set_blocking(self.w, False)
        self.args = (r,)
        self.reader = _pipe_reader

    def send(self, data: bytes) -> None:
        try:
            os.write(self.w, struct.pack("I", len(data)) + data)
        except BlockingIOError:
            pass

    def close(self):
        os.set_blocking(self.w, True)
        os.write(self.w, struct.pack("I", 3) + b"end")
        os.close(self.w)


class _Shm:
    def __init__(self):
        self.shm = shared_memory.SharedMemory(create=True, size=SHM_SIZE)
        self.seq = 0
        self.args = (self.shm.name,)
        self.reader = _shm_reader

    def send(self, data: bytes) -> None:
        buf = self.shm.buf
        self.seq += 1
        struct.pack_into("Q", buf, 0, self.seq)          # odd: writing
        struct.pack_into("I", buf, 8, len(data))
        buf[12:12 + len(data)] = data
        self.seq += 1
        struct.pack_into("Q", buf, 0, self.seq)          # even: complete

    def close(self):
        time.sleep(5 * POLL_S)
        self.send(b"end")
        time.sleep(5 * POLL_S)
        self.shm.close()
        self.shm.unlink()


MECHANISMS = {"socketpair": _Socket, "pipe": _Pipe, "shared_memory": _Shm}


def _handover(kind: str, payload: bytes, rounds: int, messages: int) -> dict:
    ctx = mp.get_context("fork")            # the reader inherits the descriptors
    mech = MECHANISMS[kind]()
    here, there = ctx.Pipe()
    proc = ctx.Process(target=mech.reader, args=(*mech.args, there), daemon=True)
    proc.start()
    if kind in ("socketpair", "pipe"):
        os.close(mech.args[0])                          # the reader's end, now in the reader
    time.sleep(1.0)                                      # the reader is up
    stamped = bytearray(payload)
    cost = []
    for _ in range(messages):
        struct.pack_into("q", stamped, 0, time.monotonic_ns())
        t = time.perf_counter_ns()
        mech.send(bytes(stamped))
        cost.append(time.perf_counter_ns() - t)
        time.sleep(0.002)
    mech.close()
    stamps = here.recv()
    proc.join(10)
    lat = sorted((b - a) / 1e3 for a, b in stamps)
    cost.sort()
    return {"send_us_median": percentile(cost, 50) / 1e3, "send_us_p99": percentile(cost, 99) / 1e3,
            "received": len(stamps), "sent": messages,
            "latency_us_median": percentile(lat, 50), "latency_us_p99": percentile(lat, 99)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--messages", type=int, default=500)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--extras-only", action="store_true",
                    help="only the snapshot and the web faceplate's publish extras")
    args = ap.parse_args(argv)
    if args.extras_only:
        take = _snapshot_source()
        base = _best_ns(take, 500, args.rounds)
        load0 = loadavg1()
        extras = _publish_extras(args.rounds)
        doc = {"machine": machine_facts(), "loops": LOOPS, "snapshot_us": base / 1e3,
               "publish_extras": {k: {**e, "ratio_to_snapshot": e["us_median"] * 1e3 / base}
                                  for k, e in extras.items()},
               "loadavg1": [load0, loadavg1()]}
        print(json.dumps(doc, indent=2))
        return 0

    take = _snapshot_source()
    snap = take()
    n = 500
    base = _best_ns(take, n, args.rounds)
    encoders = {"json": lambda: json.dumps(snap).encode(),
                "pickle": lambda: pickle.dumps(snap, 5),
                "marshal": lambda: marshal.dumps(snap)}
    enc = {k: {"us": _best_ns(f, n, args.rounds) / 1e3, "bytes": len(f())}
           for k, f in encoders.items()}
    for e in enc.values():
        e["ratio_to_snapshot"] = e["us"] * 1e3 / base
    payload = marshal.dumps(snap)
    load0 = loadavg1()
    hand = {k: _handover(k, b"\0" * 8 + payload, args.rounds, args.messages)
            for k in MECHANISMS}
    for h in hand.values():
        h["send_ratio_to_snapshot"] = h["send_us_median"] * 1e3 / base
    extras = _publish_extras(args.rounds)
    for e in extras.values():
        e["ratio_to_snapshot"] = e["us_median"] * 1e3 / base
    doc = {"machine": machine_facts(), "loops": LOOPS, "snapshot_us": base / 1e3,
           "encode": enc, "handover": hand, "publish_extras": extras,
           "loadavg1": [load0, loadavg1()]}
    if args.json:
        print(json.dumps(doc, indent=2))
        return 0
    print(f"{LOOPS} loops: taking the snapshot (light_status) {base / 1e3:.1f} us "
          f"(baseline); load {load0} -> {loadavg1()}")
    for k, e in enc.items():
        print(f"  encode {k:8s} {e['us']:7.1f} us  {e['ratio_to_snapshot']:5.2f}x  "
              f"{e['bytes']} bytes")
    for k, h in hand.items():
        print(f"  {k:13s} send median {h['send_us_median']:6.1f} us "
              f"({h['send_ratio_to_snapshot']:.2f}x) p99 {h['send_us_p99']:6.1f} us; "
              f"latency median {h['latency_us_median']:7.1f} us p99 "
              f"{h['latency_us_p99']:7.1f} us; received {h['received']}/{h['sent']}")
    for k, e in extras.items():
        print(f"  publish extra {k:9s} median {e['us_median']:6.1f} us "
              f"({e['ratio_to_snapshot']:.2f}x) p99 {e['us_p99']:6.1f} us")
    return 0


if __name__ == "__main__":
    sys.exit(main())
