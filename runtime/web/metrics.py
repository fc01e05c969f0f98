"""``GET /metrics``: the scan and the loops in the Prometheus exposition format
(prometheus_client), every name starting ``smcrt_``; made from the snapshots only.

Histograms (seconds): ``smcrt_scan_latency_seconds`` (the base scan's start after its
deadline) and ``smcrt_task_execution_seconds{task}`` (each task's execution), accumulated
here from the samples each snapshot carries (:meth:`runtime.interface_channel.ScanEnd._samples`:
the scan only copies the new samples, at most 1024 per ring and snapshot, it never sorts). Counters: ``smcrt_scans_total``,
``smcrt_scan_overruns_total``, ``smcrt_scan_skipped_periods_total``,
``smcrt_watchdog_trips_total``, ``smcrt_commands_total{verdict}`` (every interface's commands
the scan took since start: applied, refused, withdrawn),
``smcrt_web_commands_total{outcome}`` (this faceplate's: applied, refused, timeout). Gauges:
``smcrt_scan_period_seconds``, ``smcrt_scan_max_latency_seconds``,
``smcrt_snapshot_age_seconds``, per loop ``smcrt_loop_pv``/``_sp``/``_working_sp``/``_op``
(PV and OP units), ``smcrt_loop_mode{loop,mode}`` and ``smcrt_loop_quality{loop,quality}``
(1 for the current one, 0 for the others), ``smcrt_loop_alarms_active``,
``smcrt_loop_alarms_unacknowledged``, ``smcrt_runtime_alarms_active``.
"""

from __future__ import annotations

import bisect
import time
from array import array
from collections import Counter

from prometheus_client import CollectorRegistry, generate_latest
from prometheus_client.core import (CounterMetricFamily, GaugeMetricFamily,
                                    HistogramMetricFamily)

__all__ = ["BUCKETS", "Histogram", "Metrics"]

BUCKETS = (1e-5, 2.5e-5, 5e-5, 1e-4, 2.5e-4, 5e-4, 1e-3, 2.5e-3, 5e-3, 1e-2, 2.5e-2, 5e-2,
           0.1, 0.25, 0.5, 1.0)
"""Upper bounds (s) of the histogram buckets; ``+Inf`` follows."""

MODES = ("manual", "auto", "cascade")
QUALITIES = ("good", "stale", "out_of_range", "bad")


class Histogram:
    """Cumulative bucket counts of samples in ns (:data:`BUCKETS`, s)."""

    def __init__(self):
        self.counts = [0] * (len(BUCKETS) + 1)
        self.sum = 0.0
        self._bounds = [b * 1e9 for b in BUCKETS]

    def add(self, data: bytes) -> None:
        samples = array("q")
        samples.frombytes(data)
        for v in samples:
            self.counts[bisect.bisect_left(self._bounds, v)] += 1
            self.sum += v / 1e9

    def buckets(self) -> list[tuple[str, int]]:
        out, total = [], 0
        for bound, n in zip([*(repr(b) for b in BUCKETS), "+Inf"], self.counts):
            total += n
            out.append((bound, total))
        return out


class Metrics:
    """The exposition of one faceplate: :meth:`add` every snapshot, :meth:`render` on
    request (event-loop thread)."""

    def __init__(self):
        self.snapshot: dict | None = None
        self.received = 0.0                     # time.time() at the last snapshot
        self.latency = Histogram()
        self.tasks: dict[str, Histogram] = {}
        self.outcomes: Counter = Counter({"applied": 0, "refused": 0, "timeout": 0})
        self.gauges: dict = {}                  # extra gauges: name -> (help, value)
        self.registry = CollectorRegistry(auto_describe=False)
        self.registry.register(self)

    def add(self, snap: dict) -> None:
        self.snapshot, self.received = snap, time.time()
        samples = snap.get("samples") or {}
        if samples.get("latency"):
            self.latency.add(samples["latency"])
        for name, data in (samples.get("tasks") or {}).items():
            if data:
                self.tasks.setdefault(name, Histogram()).add(data)

    def render(self) -> bytes:
        return generate_latest(self.registry)

    # -- prometheus_client's collector protocol ------------------------------------------------
    def collect(self):
        snap = self.snapshot
        h = HistogramMetricFamily("smcrt_scan_latency_seconds",
                                  "Start of the base scan after its deadline (s)")
        h.add_metric([], self.latency.buckets(), self.latency.sum)
        yield h
        h = HistogramMetricFamily("smcrt_task_execution_seconds", "Execution time of a task (s)",
                                  labels=["task"])
        for name, hist in sorted(self.tasks.items()):
            h.add_metric([name], hist.buckets(), hist.sum)
        yield h
        c = CounterMetricFamily("smcrt_web_commands", "Commands sent by this web faceplate "
                                "by outcome", labels=["outcome"])
        for outcome, n in sorted(self.outcomes.items()):
            c.add_metric([outcome], n)
        yield c
        for name, (text, value) in sorted(self.gauges.items()):
            yield GaugeMetricFamily(name, text, value=value)
        if snap is None:
            return
        sc = snap["scan"]
        for name, key, text in (("smcrt_scans", "scans", "Scans run"),
                                ("smcrt_scan_overruns", "overruns", "Scans that overran"),
                                ("smcrt_scan_skipped_periods", "skipped_periods",
                                 "Periods skipped after overruns"),
                                ("smcrt_watchdog_trips", "watchdog_trips", "Watchdog trips")):
            yield CounterMetricFamily(name, text, value=sc[key])
        c = CounterMetricFamily("smcrt_commands", "Commands of every interface taken by the "
                                "scan, by verdict", labels=["verdict"])
        for verdict, n in sorted((sc.get("command_counts") or {}).items()):
            c.add_metric([verdict], n)
        yield c
        yield GaugeMetricFamily("smcrt_scan_period_seconds", "Scan period (s)",
                                value=sc["period"])
        yield GaugeMetricFamily("smcrt_scan_max_latency_seconds", "Largest start latency (s)",
                                value=sc["max_latency_us"] / 1e6)
        yield GaugeMetricFamily("smcrt_snapshot_age_seconds", "Age of the newest snapshot (s)",
                                value=max(0.0, time.time() - snap["wall_time"]))
        loops = snap["loops"]
        for metric, key, text in (("smcrt_loop_pv", "pv", "Process value (PV units)"),
                                  ("smcrt_loop_sp", "sp_target", "Set point (PV units)"),
                                  ("smcrt_loop_working_sp", "sp",
                                   "Working set point after the ramp (PV units)"),
                                  ("smcrt_loop_op", "op", "Output (OP units)")):
            g = GaugeMetricFamily(metric, text, labels=["loop"])
            for name, st in loops.items():
                g.add_metric([name], float(st[key]))
            yield g
        for metric, key, values, text in (("smcrt_loop_mode", "mode", MODES, "Mode (1: current)"),
                                          ("smcrt_loop_quality", "quality", QUALITIES,
                                           "PV quality (1: current)")):
            g = GaugeMetricFamily(metric, text, labels=["loop", key])
            for name, st in loops.items():
                for v in values:
                    g.add_metric([name, v], 1.0 if st[key] == v else 0.0)
            yield g
        active = GaugeMetricFamily("smcrt_loop_alarms_active", "Active alarms", labels=["loop"])
        unack = GaugeMetricFamily("smcrt_loop_alarms_unacknowledged",
                                  "Alarms not acknowledged", labels=["loop"])
        for name, st in loops.items():
            states = (st.get("alarm_states") or {}).values()
            active.add_metric([name], len(st["alarms"]))
            unack.add_metric([name], sum(1 for a in states
                                         if a.get("active") and not a.get("acknowledged")))
        yield active
        yield unack
        yield GaugeMetricFamily("smcrt_runtime_alarms_active", "Active runtime alarms",
                                value=sum(1 for a in (snap.get("alarms") or {}).values()
                                          if a.get("active")))
