"""``smcrt plot``: PNG of a trend recorded by :class:`runtime.trend.TrendRecorder`.

    smcrt plot TREND.csv [--out PNG] [--loop NAME ...] [--all-files] [--dpi N]

For each loop, two axes against the wall-clock time (UTC, from the trend's ``utc`` column;
against ``t`` in s for a lockstep trend, which has none): SP and PV on top, OP below, each
labelled with the loop's unit (``pv_unit``, ``op_unit``). MANUAL periods are
shaded grey on both; periods where the PV quality is not ``GOOD`` are shaded red on the top
axes (a BAD PV is NaN, so its line has a gap there); samples where the output was held at a
limit are marked on the OP axes. ``--all-files`` includes the rotated files ``TREND.csv.N``
(oldest first). Default output: ``TREND.png`` beside the CSV.

A bump test's record (``smcrt bumptest --record STEP.csv``: columns ``t,u,y``) is drawn the
same way, PV ``y`` over OP ``u`` against ``t`` (s), with the model identified from it
(``--kind foptd|ifoptd``, default foptd) overlaid: its step response from the recorded step,
and the model and fit (NRMSE, R^2) in the legend.

    smcrt plot STEP.csv [--kind foptd|ifoptd] [--out PNG]

Exit codes: 0 written; 2 missing file, a CSV that is neither a trend nor a step record (missing
columns, malformed row), an unknown ``--loop``, no rows, or a record no model fits (message on
stderr).
"""

from __future__ import annotations

import argparse
import math
import sys
from datetime import timedelta
from pathlib import Path

from runtime.trend import read_trend

MAX_LOOPS = 12
"""More loops than this in one PNG are unreadable: the command asks for ``--loop``."""


def _runs(t: list[float], mask: list[bool]) -> list[tuple[float, float]]:
    """``(start, end)`` times of the runs where ``mask`` holds; a run lasts until the next
    sample (the last one for one sample period beyond the final sample)."""
    n = len(t)
    if n > 1:
        last_dt = t[-1] - t[-2]
    else:                                   # one sample: one second wide
        last_dt = 1.0 if isinstance(t[0], (int, float)) else timedelta(seconds=1)
    spans, start = [], None
    for i, m in enumerate(mask):
        if m and start is None:
            start = i
        elif not m and start is not None:
            spans.append((t[start], t[i]))
            start = None
    if start is not None:
        spans.append((t[start], t[-1] + last_dt))
    return spans


def _time_axis(cols: dict) -> tuple[list, bool]:
    """The x values of one loop: its ``utc`` times as datetimes when every row has one, else
    ``t`` (s); and whether they are wall-clock times."""
    from datetime import datetime
    utc = cols.get("utc") or []
    if utc and all(utc):
        try:
            return [datetime.fromisoformat(u) for u in utc], True
        except ValueError:
            pass
    return cols["t"], False


def _unit(values) -> str:
    """The unit a loop's rows name (the last one given)."""
    return next((u for u in reversed(values or []) if u), "")


def render(trend: dict[str, dict[str, list]], out: Path, *, title: str = "",
           dpi: int = 100) -> None:
    """Draw ``trend`` (as returned by :func:`runtime.trend.read_trend`) into the PNG ``out``."""
    figure(trend, title=title, dpi=dpi).savefig(out, format="png")


def figure(trend: dict[str, dict[str, list]], *, title: str = "", dpi: int = 100):
    """The matplotlib ``Figure`` of :func:`render`: two axes per loop, SP/PV over OP."""
    from matplotlib.figure import Figure  # Agg through savefig; no pyplot global state

    loops = list(trend)
    fig = Figure(figsize=(10.0, 4.2 * len(loops)), dpi=dpi, layout="constrained")
    grid = fig.add_gridspec(2 * len(loops), 1, height_ratios=[2, 1] * len(loops))
    for k, name in enumerate(loops):
        c = trend[name]
        t, wall = _time_axis(c)
        top = fig.add_subplot(grid[2 * k])
        bottom = fig.add_subplot(grid[2 * k + 1], sharex=top)
        manual = [m.upper() == "MANUAL" for m in c["mode"]]
        bad = [q.upper() != "GOOD" for q in c["quality"]]
        for i, (a, b) in enumerate(_runs(t, manual)):
            for ax in (top, bottom):
                ax.axvspan(a, b, color="0.6", alpha=0.25, lw=0,
                           label="MANUAL" if i == 0 and ax is top else None)
        for i, (a, b) in enumerate(_runs(t, bad)):
            top.axvspan(a, b, color="tab:red", alpha=0.18, lw=0,
                        label="PV quality not GOOD" if i == 0 else None)
        top.plot(t, c["sp"], color="tab:blue", lw=1.2, drawstyle="steps-post", label="SP")
        top.plot(t, c["pv"], color="tab:green", lw=1.2, label="PV")
        bottom.plot(t, c["op"], color="tab:orange", lw=1.2, drawstyle="steps-post",
                    label="OP")
        lim_t = [ti for ti, lim in zip(t, c["limited"]) if lim]
        if lim_t:
            lim_op = [op for op, lim in zip(c["op"], c["limited"]) if lim]
            bottom.plot(lim_t, lim_op, ls="none", marker="|", ms=6, color="tab:red",
                        label="output limited")
        pv_unit, op_unit = _unit(c.get("pv_unit")), _unit(c.get("op_unit"))
        _label(top, bottom, f"{name}" + (f"  ({title})" if title else ""),
               f"SP, PV ({pv_unit})" if pv_unit else "SP, PV (no unit configured)",
               f"OP ({op_unit})" if op_unit else "OP (no unit configured)",
               "UTC" if wall else "t (s), scan time of a lockstep run")
    return fig


def _label(top, bottom, title: str, top_y: str, bottom_y: str, x: str) -> None:
    """Title, axis labels, grids and legends of a pair of axes (SP/PV over OP)."""
    top.set_title(title, loc="left")
    top.set_ylabel(top_y)
    bottom.set_ylabel(bottom_y)
    bottom.set_xlabel(x)
    for ax in (top, bottom):
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small",
                  borderaxespad=0.0)
    top.tick_params(labelbottom=False)


def _is_step_record(path: Path) -> bool:
    """A ``t,u,y`` CSV (a bump test's record) rather than a trend."""
    try:
        with open(path, encoding="utf-8") as f:
            names = [h.strip().lower() for h in f.readline().split(",")]
    except (OSError, UnicodeDecodeError):
        return False
    return {"t", "u", "y"} <= set(names) and "loop" not in names


def step_figure(t, u, y, fit, *, title: str = "", dpi: int = 100):
    """PV ``y`` with the step response of ``fit`` (an
    :class:`~runtime.identify.IdentificationResult`) over OP ``u``, against ``t`` (s)."""
    from matplotlib.figure import Figure

    from runtime.identify import step_response
    fig = Figure(figsize=(10.0, 4.2), dpi=dpi, layout="constrained")
    grid = fig.add_gridspec(2, 1, height_ratios=[2, 1])
    top = fig.add_subplot(grid[0])
    bottom = fig.add_subplot(grid[1], sharex=top)
    d, m = fit.details, fit.model
    top.plot(t, y, color="tab:green", lw=1.2, label="PV (recorded)")
    top.plot(t, step_response(m, t, d["t_step"], d["du"], d["y0"]), color="k", lw=1.0,
             ls="--", label=(f"{m.kind}: K {m.gain:.4g}, tau {m.tau:.4g} s, "
                             f"theta {m.dead_time:.4g} s\nNRMSE {fit.nrmse:.3g}, "
                             f"R^2 {fit.r_squared:.4f}"))
    top.axvline(d["t_step"], color="0.5", lw=0.8, ls=":")
    bottom.plot(t, u, color="tab:orange", lw=1.2, drawstyle="steps-post", label="OP")
    _label(top, bottom, f"bump test{f'  ({title})' if title else ''}", "PV", "OP", "t (s)")
    return fig


def _run_step(args: argparse.Namespace, path: Path) -> int:
    from runtime.identify import identify, load_step_csv
    try:
        t, u, y = load_step_csv(path)
        fit = identify(t, u, y, args.kind)
    except (ValueError, ArithmeticError) as exc:
        return _error(f"{path}: no model fits this step record: {exc}")
    out = Path(args.out) if args.out else path.with_suffix(".png")
    try:
        step_figure(t, u, y, fit, title=path.name, dpi=args.dpi).savefig(out, format="png")
    except OSError as exc:
        return _error(f"cannot write {out}: {exc}")
    print(out)
    return 0


def run(args: argparse.Namespace) -> int:
    path = Path(args.trend)
    if _is_step_record(path):
        return _run_step(args, path)
    try:
        trend = read_trend(path, include_rotated=args.all_files)
    except FileNotFoundError:
        return _error(f"no such trend file: {path}")
    except (ValueError, UnicodeDecodeError, OSError) as exc:
        return _error(f"{path} is not a readable trend: {exc}")
    if args.loop:
        unknown = [name for name in args.loop if name not in trend]
        if unknown:
            return _error(f"loop(s) {', '.join(unknown)} not in {path}; it has: "
                          f"{', '.join(trend) or 'no loops'}")
        trend = {name: trend[name] for name in dict.fromkeys(args.loop)}
    trend = {name: cols for name, cols in trend.items() if cols["t"]}
    if not trend:
        return _error(f"{path} has no rows to plot")
    if len(trend) > MAX_LOOPS:
        return _error(f"{path} has {len(trend)} loops, more than {MAX_LOOPS} in one image; "
                      "choose with --loop NAME")
    for name, cols in trend.items():
        if not any(math.isfinite(v) for v in cols["t"]):
            return _error(f"loop {name}: no finite time stamps")
    out = Path(args.out) if args.out else path.with_suffix(".png")
    try:
        render(trend, out, title=path.name, dpi=args.dpi)
    except OSError as exc:
        return _error(f"cannot write {out}: {exc}")
    print(out)
    return 0


def _error(message: str) -> int:
    print(f"smcrt plot: error: {message}", file=sys.stderr)
    return 2


def _dpi(text: str) -> int:
    value = int(text)
    if not 20 <= value <= 600:
        raise argparse.ArgumentTypeError(f"dpi must be between 20 and 600, got {value}")
    return value


def register(sub) -> None:
    p = sub.add_parser("plot", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("trend", metavar="TREND.csv",
                   help="trend file written by the runtime, or a bump test's record (t,u,y)")
    p.add_argument("--out", metavar="PNG", help="output image (default: TREND.png)")
    p.add_argument("--loop", action="append", metavar="NAME",
                   help="plot only this loop (repeatable; default: every loop)")
    p.add_argument("--all-files", action="store_true",
                   help="include the rotated files TREND.csv.N, oldest first")
    p.add_argument("--dpi", type=_dpi, default=100, help="resolution, dots per inch (100)")
    p.add_argument("--kind", choices=("foptd", "ifoptd"), default="foptd",
                   help="model fitted to a bump test's record (default foptd)")
    p.set_defaults(func=run)
