"""``smcrt paper``: reproduce Section 4 of the paper (identification, tunings, runs, figures).

Results go to stdout (Markdown tables, or JSON with ``--json``); progress goes to stderr (a
rich progress bar on a terminal, plain lines otherwise). Figures are PNG files in ``--out``.
Exit code 0 when everything ran, 1 when a run failed, 2 on bad usage.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

DEFAULT_OUT = "out/paper"


def _ts(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(v) or not 0.0 < v <= 1.0:
        raise argparse.ArgumentTypeError(f"sample period must be in (0, 1] UT, got {text}")
    return v


def register(sub) -> None:
    from runtime.paper.run import DEFAULT_TS

    p = sub.add_parser(
        "paper",
        description="Identify eqs 36/38/40, tune every controller of Section 4 from the printed "
                    "tables and from the equations, run the closed loops on the exact plants, "
                    "and report metrics, the paper's claims and figures like Figs 6-11.")
    p.add_argument("--json", action="store_true", help="print the full report as JSON")
    p.add_argument("--out", default=DEFAULT_OUT, metavar="DIR",
                   help=f"directory for the PNG figures (default {DEFAULT_OUT})")
    p.add_argument("--ts", type=_ts, default=DEFAULT_TS, metavar="TS",
                   help=f"sample period of the runs, UT (default {DEFAULT_TS})")
    p.add_argument("--no-figures", action="store_true", help="do not write figures")
    p.add_argument("--case", action="append", choices=("4.1", "4.2", "4.3"), dest="cases",
                   help="run only this case (repeatable; default all)")
    p.add_argument("--convergence", action="store_true",
                   help="also run at TS/2 and print the metric differences (doubles the time)")
    p.set_defaults(func=run)


class _Progress:
    """Progress on stderr: a rich bar on a terminal, one plain line per step otherwise."""

    def __init__(self, stream=sys.stderr):
        self.stream = stream
        self._bar = None
        self._task = None
        if stream.isatty():
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

            self._bar = Progress(TextColumn("{task.description}"), BarColumn(),
                                 MofNCompleteColumn(), console=Console(file=stream),
                                 transient=True)

    def __enter__(self):
        if self._bar is not None:
            self._bar.__enter__()
        return self

    def __exit__(self, *exc):
        if self._bar is not None:
            self._bar.__exit__(*exc)

    def __call__(self, done: int, total: int, label: str) -> None:
        if self._bar is None:
            print(f"[{done}/{total}] {label}", file=self.stream, flush=True)
            return
        if self._task is None:
            self._task = self._bar.add_task(label, total=total)
        self._bar.update(self._task, completed=done, description=label)


def run(args) -> int:
    from runtime.paper.report import convergence_table, render
    from runtime.paper.run import run_paper, timed

    cases = tuple(args.cases) if args.cases else None
    with _Progress() as progress:
        report, seconds = timed(run_paper, args.ts, progress=progress, cases=cases,
                                keep_trends=not args.no_figures)
        fine = None
        if args.convergence:
            fine = run_paper(args.ts / 2.0, progress=progress, cases=cases,
                             identification=False, keep_trends=False)
    if not args.no_figures:
        from runtime.paper.figures import write_figures

        report.figures = write_figures(report, args.out)
    print(f"paper: {len(report.runs)} runs in {seconds:.1f} s at Ts = {args.ts:g} UT; "
          f"{len(report.missing)} missing result(s)", file=sys.stderr)
    if args.json:
        doc = report.to_dict()
        if fine is not None:
            doc["convergence"] = {"ts": fine.ts, "runs": [r.to_dict() for r in fine.runs]}
        json.dump(doc, sys.stdout, indent=2, allow_nan=False)
        sys.stdout.write("\n")
    else:
        sys.stdout.write(render(report))
        if fine is not None:
            sys.stdout.write(f"\n## Convergence: Ts = {args.ts:g} vs Ts/2 = {fine.ts:g}\n\n"
                             + convergence_table(report, fine) + "\n")
    failed = [r for r in report.runs if r.status == "failed"]
    for r in failed:
        print(f"paper: {r.case} {r.comparison.display}: {r.reason}", file=sys.stderr)
    return 1 if failed else 0
