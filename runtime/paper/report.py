"""Plain-text (Markdown pipe-table) rendering of a :class:`runtime.paper.run.PaperReport`.

The tables read in a terminal and paste unchanged into ``docs/paper-reproduction.md``.
"""

from __future__ import annotations

import math

from runtime.paper.run import PaperReport, RunResult


def fmt(x, digits: int = 4) -> str:
    """A number to ``digits`` significant digits; ``-`` for None, ``nan``/``inf`` as such."""
    if x is None:
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int):
        return str(x)
    if isinstance(x, str):
        return x
    if not math.isfinite(x):
        return str(x)
    if x == 0.0:
        return "0"
    return f"{x:.{digits}g}"


def table(header: list[str], rows: list[list]) -> str:
    cells = [[fmt(c) for c in row] for row in rows]
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(c.replace("|", "/") for c in row) + " |" for row in cells]
    return "\n".join(lines)


def _model(d: dict) -> str:
    kind = "IFOPTD" if d["kind"] == "ifoptd" else "FOPTD"
    return f"{kind}(K={fmt(d['gain'])}, tau={fmt(d['tau'])}, t0={fmt(d['dead_time'])})"


def identification_table(report: PaperReport) -> str:
    if report.identification is None:
        return "Identification not run."
    rows = []
    for r in report.identification:
        i, p = r["identified"], r["paper"]
        rows.append([r["plant"], r["method"], i["gain"], i["tau"], i["dead_time"],
                     f"{r['paper_model_equation']}: {fmt(p['tau'])}, {fmt(p['dead_time'])}",
                     r["difference"]["tau"], r["difference"]["dead_time"], r["nrmse"]])
    return table(["plant", "method", "K", "tau", "t0", "paper (tau, t0)", "d tau", "d t0",
                  "NRMSE"], rows)


def tuning_table(report: PaperReport) -> str:
    rows = []
    for t in report.tunings:
        tab, eq = t.get("table"), t.get("equations")
        tab_p = tab["params"] if tab and tab["status"] == "ok" else {}
        eq_p = eq["params"] if eq and eq["status"] == "ok" else {}
        keys = list(dict.fromkeys([*tab_p, *eq_p]))
        if not keys:
            reason = (tab or eq or {}).get("reason", "not run")
            rows.append([t["case"], t["law"], "-", "-", "-", f"missing: {reason}"])
            continue
        for k in keys:
            note = ""
            if tab and tab["status"] != "ok":
                note = f"table: {tab['status']}"
            if eq and eq["status"] != "ok":
                note = f"equations: {eq['status']} ({eq['reason']})"
            rows.append([t["case"], t["law"], k, tab_p.get(k), eq_p.get(k), note])
    return table(["case", "law", "param", "printed table", "equations (tune)", "note"], rows)


def tuning_models(report: PaperReport) -> str:
    rows = []
    for t in report.tunings:
        for src in ("table", "equations"):
            e = t.get(src)
            if e and e["status"] == "ok":
                rows.append([t["case"], t["law"], src, _model(e["model"])])
    return table(["case", "law", "tuning", "model the law is built on"], rows)


def _metric_row(r: RunResult) -> list:
    c = r.comparison
    head = [c.label, c.tuning, c.error_reading or "-"]
    if r.metrics is None:
        return head + [f"{r.status}: {r.reason}"] + ["-"] * 9
    s, ld = r.metrics.setpoint, r.metrics.load
    return head + [s.iae, s.ise, s.overshoot_pct, s.rise_time, s.settling_time,
                   s.total_variation_u, ld.iae, ld.peak_error, ld.settling_time,
                   ld.total_variation_u if not r.metrics.growing else
                   f"{fmt(ld.total_variation_u)} (growing)"]


METRIC_HEADER = ["controller", "tuning", "error reading", "IAE sp", "ISE sp", "overshoot %",
                 "rise s", "settling sp s", "TV u sp", "IAE load", "peak load", "settling load s",
                 "TV u load"]


def metrics_tables(report: PaperReport) -> str:
    parts = []
    for case in report.cases:
        for sc in case.scenarios:
            runs = [r for r in report.runs if r.case == case.key and r.scenario.key == sc.key]
            parts.append(f"Case {case.key}, {sc.key}: {sc.title} (plant {case.plant_equation}"
                         f"{'' if sc.plant.dead_time == case.scenarios[0].plant.dead_time else f' with t0 = {fmt(sc.plant.dead_time)}'}"
                         f", 0-{fmt(sc.t_end)} UT)\n\n"
                         + table(METRIC_HEADER, [_metric_row(r) for r in runs]))
    return "\n\n".join(parts)


def claims_table(report: PaperReport) -> str:
    return table(["case", "claim", "tuning", "verdict", "evidence"],
                 [[c["case"], c["claim"], c["tuning"], c["verdict"], c["evidence"]]
                  for c in report.claims])


def render(report: PaperReport) -> str:
    out = [f"# smcrt paper: Section 4 reproduction (Ts = {fmt(report.ts)} UT)", "",
           "## Identification (reaction curve on the exact step response)", "",
           identification_table(report), "",
           "## Tuning: printed tables vs equations", "", tuning_table(report), "",
           tuning_models(report), "",
           "## Metrics (IAE/ISE: PV x UT; settling: 2 % band; TV u: sum |du|)", "",
           metrics_tables(report), "", "## Claims of the paper", "", claims_table(report), ""]
    missing = report.missing
    out += ["## Missing results", ""]
    out += [f"- {m}" for m in missing] if missing else ["none"]
    if report.figures:
        out += ["", "## Figures", ""] + [f"- {f}" for f in report.figures]
    return "\n".join(out) + "\n"


def convergence_table(coarse: PaperReport, fine: PaperReport) -> str:
    """Metric differences between runs at ``Ts`` and ``Ts/2`` (same cases)."""
    rows = []
    for a in coarse.runs:
        b = fine.run(a.case, a.scenario.key, a.comparison.key)
        if a.metrics is None or b is None or b.metrics is None:
            continue
        sa, sb, la, lb = a.metrics.setpoint, b.metrics.setpoint, a.metrics.load, b.metrics.load
        rel = lambda x, y: abs(x - y) / max(abs(y), 1e-12)  # noqa: E731
        rows.append([a.case, a.scenario.key, a.comparison.display, sa.iae, sb.iae,
                     rel(sa.iae, sb.iae), la.iae, lb.iae, rel(la.iae, lb.iae),
                     abs(sa.overshoot_pct - sb.overshoot_pct),
                     f"{fmt(a.metrics.growing)} / {fmt(b.metrics.growing)}"])
    return table(["case", "scenario", "controller", f"IAE sp Ts={fmt(coarse.ts)}",
                  f"IAE sp Ts={fmt(fine.ts)}", "rel diff", f"IAE load Ts={fmt(coarse.ts)}",
                  f"IAE load Ts={fmt(fine.ts)}", "rel diff", "overshoot diff (pp)",
                  "growing (Ts / Ts/2)"], rows)


__all__ = ["claims_table", "convergence_table", "fmt", "identification_table",
           "metrics_tables", "render", "table", "tuning_table"]
