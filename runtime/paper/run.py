"""Run every comparison of Section 4 and collect tunings, metrics and the paper's claims.

:func:`run_paper` is what ``smcrt paper`` calls. It never fakes a result: a law or tool that
raises (in its tuning rule, its constructor or the simulation) is reported as ``status =
"failed"`` with the reason, and a loop that blows up as ``"diverged"``; the claims that depend on
such a result are reported as ``"not evaluated"``. A comparison naming a law kind that is not
registered is an error of the case table: the registry's ``ValueError`` propagates.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from runtime.metrics import LoopMetrics
from runtime.paper.cases import Case, CaseProfile, Comparison, paper_cases
from runtime.laws import law_class
from runtime.paper.controllers import build, resolve
from runtime.paper.simulate import Trend, simulate, trend_metrics

DEFAULT_TS = 0.05
"""Sample period of the paper runs, s (UT): 1/26 of the reduced models' tau (1.3), half the
smallest lag of the true plants (0.1 in eq 40). The plants are simulated exactly at any Ts, so
Ts affects only the controllers' discretisation; ``smcrt paper --convergence`` compares with
Ts/2."""

Progress = Callable[[int, int, str], None]
"""``progress(done, total, label)``: called before each run (done = runs finished)."""


@dataclass
class RunResult:
    """One comparison on one scenario."""

    case: str
    scenario: CaseProfile
    comparison: Comparison
    status: str                      # "ok", "missing", "failed", "diverged"
    reason: str = ""
    params: dict = field(default_factory=dict)
    sources: dict = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    metrics: LoopMetrics | None = None
    trend: Trend | None = None

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def to_dict(self) -> dict:
        c = self.comparison
        return {
            "case": self.case,
            "scenario": self.scenario.key,
            "key": c.key,
            "label": c.label,
            "law": c.law,
            "tuning": c.tuning,
            "error_reading": c.error_reading,
            "model": c.model.to_dict(),
            "model_source": c.model_source,
            "status": self.status,
            "reason": self.reason,
            "params": dict(self.params),
            "sources": dict(self.sources),
            "notes": list(self.notes),
            "metrics": None if self.metrics is None else self.metrics.to_dict(),
        }


@dataclass
class PaperReport:
    ts: float
    cases: tuple[Case, ...]
    runs: list[RunResult]
    identification: list[dict] | None
    claims: list[dict] = field(default_factory=list)
    tunings: list[dict] = field(default_factory=list)
    figures: list[str] = field(default_factory=list)

    def run(self, case: str, scenario: str, key: str) -> RunResult | None:
        for r in self.runs:
            if r.case == case and r.scenario.key == scenario and r.comparison.key == key:
                return r
        return None

    @property
    def missing(self) -> list[str]:
        """One line per result that could not be produced (a failure)."""
        out = []
        seen = set()
        for r in self.runs:
            if r.status == "failed" and (r.comparison.key, r.reason) not in seen:
                seen.add((r.comparison.key, r.reason))
                out.append(f"{r.case} {r.comparison.display}: {r.status}: {r.reason}")
        return out

    def to_dict(self) -> dict:
        return {
            "ts": self.ts,
            "identification": self.identification,
            "cases": [
                {"case": c.key, "title": c.title, "plant": c.plant_equation,
                 "model": c.model.to_dict(), "model_equation": c.model_equation,
                 "table": c.table, "scenarios": [s.to_dict() for s in c.scenarios],
                 "claims": list(c.claims)}
                for c in self.cases
            ],
            "tunings": self.tunings,
            "runs": [r.to_dict() for r in self.runs],
            "claims": self.claims,
            "missing": self.missing,
            "figures": list(self.figures),
        }


def _run_one(case: Case, scenario: CaseProfile, comp: Comparison, ts: float,
             resolved: dict) -> RunResult:
    res = RunResult(case.key, scenario, comp, "ok")
    key = comp.key
    if key not in resolved:
        law_class(comp.law)                # an unknown law kind: ValueError, not a result
        try:
            resolved[key] = ("ok",) + resolve(comp)
        except Exception as exc:           # a tuning rule that raises: report, keep going
            resolved[key] = ("failed", f"tuning raised {type(exc).__name__}: {exc}")
    entry = resolved[key]
    if entry[0] != "ok":
        res.status, res.reason = entry
        return res
    _, res.params, res.sources, res.notes = entry
    try:
        law = build(comp, ts, res.params)
    except Exception as exc:
        res.status, res.reason = "failed", f"law rejected the tuning: {type(exc).__name__}: {exc}"
        return res
    try:
        trend = simulate(law, scenario, ts)
    except Exception as exc:
        res.status, res.reason = "failed", f"simulation raised {type(exc).__name__}: {exc}"
        return res
    res.trend = trend
    if not trend.finite:
        res.status, res.reason = "diverged", "the loop blew up (|y| or |u| > 1e6)"
        return res
    res.metrics = trend_metrics(trend, scenario)
    return res


def _tunings(report: PaperReport) -> list[dict]:
    """Per case and law: the printed table next to what the equations give."""
    out = []
    for case in report.cases:
        laws = []
        for c in case.comparisons:
            if c.law not in laws:
                laws.append(c.law)
        for law in laws:
            row = {"case": case.key, "law": law, "table": case.table}
            for tuning in ("table", "equations"):
                runs = [r for r in report.runs if r.case == case.key and r.comparison.law == law
                        and r.comparison.tuning == tuning]
                first = runs[0] if runs else None
                if first is None:
                    row[tuning] = None
                    continue
                params = {k: v for k, v in first.params.items() if k != "error_reading"}
                row[tuning] = {"status": "ok" if first.status in ("ok", "diverged")
                               else first.status, "reason": first.reason, "params": params,
                               "model": first.comparison.model.to_dict(),
                               "sources": first.sources}
            out.append(row)
    return out


def run_paper(ts: float = DEFAULT_TS, *, progress: Progress | None = None,
              cases: tuple[str, ...] | None = None, identification: bool = True,
              keep_trends: bool = True) -> PaperReport:
    """Run the cases of Section 4 (all, or those named in ``cases``) at sample period ``ts``."""
    if not (isinstance(ts, (int, float)) and math.isfinite(ts) and 0.0 < ts <= 1.0):
        raise ValueError(f"ts must be a sample period in (0, 1] s, got {ts!r}")
    selected = tuple(c for c in paper_cases() if cases is None or c.key in cases)
    jobs = [(case, sc, comp) for case in selected for sc in case.scenarios
            for comp in case.comparisons]
    total = len(jobs) + (1 if identification else 0)
    report = PaperReport(ts=float(ts), cases=selected, runs=[], identification=None)
    done = 0
    if identification:
        if progress:
            progress(done, total, "identification of eqs 36, 38, 40")
        from runtime.paper.identification import identify_paper_plants
        report.identification = identify_paper_plants()
        done += 1
    resolved: dict = {}
    for case, sc, comp in jobs:
        if progress:
            progress(done, total, f"{case.key} {sc.key}: {comp.display}")
        r = _run_one(case, sc, comp, float(ts), resolved)
        if not keep_trends:
            r.trend = None
        report.runs.append(r)
        done += 1
    if progress:
        progress(done, total, "done")
    report.tunings = _tunings(report)
    from runtime.paper.claims import evaluate_claims
    report.claims = evaluate_claims(report)
    return report


def timed(fn, *args, **kwargs):
    """``(result, seconds)``: wall time of a harness call (for the CLI's summary line only)."""
    t0 = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - t0


__all__ = ["DEFAULT_TS", "PaperReport", "RunResult", "run_paper"]
