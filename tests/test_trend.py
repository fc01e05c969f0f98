"""Trend recorder: exact round trip, byte-identical reruns, rotation, buffering, restarts."""

from __future__ import annotations

import enum
import math
import struct

import numpy as np
import pytest

from runtime.trend import COLUMNS, HEADER, NAN, TrendRecorder, read_trend, trend_files


class Mode(enum.Enum):
    MANUAL = "man"
    AUTO = "auto"


TRICKY = [0.0, -0.0, 0.1 + 0.2, 1 / 3, 5e-324, 2.2250738585072014e-308, 1.7976931348623157e308,
          -123456.789e-7, math.inf, -math.inf, math.nan]


def bits(x: float) -> bytes:
    return struct.pack("<d", x)


def scenario(rec: TrendRecorder, n: int = 200) -> None:
    """Two loops interleaved, values from a deterministic but irregular sequence."""
    x = 0.123456789
    for k in range(n):
        x = 3.99 * x * (1.0 - x)  # logistic map: full-precision, irregular digits
        t = k * 0.1
        rec.record(t, "TIC101", 50.0 + x, 49.0 + x / 3, 100.0 * x, Mode.AUTO if k % 7 else
                   Mode.MANUAL, "GOOD" if k % 11 else "BAD", k % 5 == 0)
        rec.record(t, "LIC-2", x, math.nan if k % 13 == 0 else x * x, -x, "CASCADE",
                   "STALE", False)


def test_round_trip_is_bit_identical(tmp_path):
    path = tmp_path / "trend.csv"
    with TrendRecorder(path) as rec:
        for i, v in enumerate(TRICKY):
            rec.record(i * 0.01, "A", v, np.float64(v), -v, Mode.MANUAL, "GOOD", bool(i % 2))
    back = read_trend(path)
    assert list(back) == ["A"]
    a = back["A"]
    assert set(a) == set(COLUMNS) - {"loop"}
    for col, sign in (("sp", 1.0), ("pv", 1.0), ("op", -1.0)):
        for got, want in zip(a[col], TRICKY):
            want = sign * want
            if math.isnan(want):
                assert got is NAN
            else:
                assert bits(got) == bits(want), (col, got, want)
    assert a["t"] == [i * 0.01 for i in range(len(TRICKY))]
    assert a["mode"] == ["MANUAL"] * len(TRICKY)
    assert a["quality"] == ["GOOD"] * len(TRICKY)
    assert a["limited"] == [bool(i % 2) for i in range(len(TRICKY))]
    text = path.read_text()
    assert text.startswith(HEADER) and ",nan," in text and ",inf," in text


def test_two_runs_give_identical_files_and_equal_trends(tmp_path):
    for name in ("a.csv", "b.csv"):
        with TrendRecorder(tmp_path / name) as rec:
            scenario(rec)
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()
    a, b = read_trend(tmp_path / "a.csv"), read_trend(tmp_path / "b.csv")
    assert any(math.isnan(v) for v in a["LIC-2"]["pv"])
    assert a == b  # NaN read back as the one NAN object compare equal in lists
    assert list(a) == ["TIC101", "LIC-2"] and len(a["TIC101"]["t"]) == 200


def test_rotation_keeps_header_in_every_file_and_never_splits_a_row(tmp_path):
    path = tmp_path / "trend.csv"
    with TrendRecorder(path, max_bytes=2000, backups=50, buffer_bytes=512) as rec:
        scenario(rec, n=100)
    paths = trend_files(path)
    assert len(paths) > 5 and paths[-1] == path
    assert [p.name for p in paths[:-1]] == [f"trend.csv.{i}" for i in range(len(paths) - 1, 0,
                                                                                -1)]
    for p in paths:
        data = p.read_bytes()
        assert data.startswith(HEADER.encode()) and data.endswith(b"\n")
        assert len(data) <= 2000
        assert data.count(HEADER.encode()) == 1
    with TrendRecorder(tmp_path / "whole.csv", max_bytes=0) as rec:
        scenario(rec, n=100)
    assert read_trend(path, include_rotated=True) == read_trend(tmp_path / "whole.csv")


def test_rotation_drops_the_oldest_beyond_backups(tmp_path):
    path = tmp_path / "trend.csv"
    with TrendRecorder(path, max_bytes=1500, backups=2, buffer_bytes=0) as rec:
        scenario(rec, n=100)
    assert [p.name for p in trend_files(path)] == ["trend.csv.2", "trend.csv.1", "trend.csv"]
    kept = read_trend(path, include_rotated=True)["TIC101"]["t"]
    assert kept[-1] == 99 * 0.1 and kept[0] > 0.0
    assert kept == [k * 0.1 for k in range(100 - len(kept), 100)]  # contiguous, newest kept


def test_rows_are_buffered_until_flush_or_size(tmp_path):
    path = tmp_path / "trend.csv"
    rec = TrendRecorder(path, buffer_bytes=10_000)
    rec.record(0.0, "A", 1.0, 2.0, 3.0, "AUTO", "GOOD", False)
    assert path.read_text() == HEADER
    rec.flush()
    assert len(read_trend(path)["A"]["t"]) == 1
    for k in range(1, 400):  # about 40 bytes each: the buffer fills and is written
        rec.record(k * 1.0, "A", 1.0, 2.0, 3.0, "AUTO", "GOOD", False)
    assert 200 < len(read_trend(path)["A"]["t"]) < 400
    rec.close()
    assert len(read_trend(path)["A"]["t"]) == 400
    rec.close()  # idempotent
    with pytest.raises(ValueError, match="closed"):
        rec.record(1.0, "A", 1.0, 2.0, 3.0, "AUTO", "GOOD", False)


def test_flush_every_s_uses_scan_time(tmp_path):
    path = tmp_path / "trend.csv"
    rec = TrendRecorder(path, buffer_bytes=1 << 20, flush_every_s=1.0)
    for k in range(25):
        rec.record(k * 0.1, "A", 1.0, 2.0, 3.0, "AUTO", "GOOD", False)
    # flushed at t = 0.0, 1.0 and 2.0 (the row that reaches each instant is written with it)
    assert read_trend(path)["A"]["t"][-1] == 20 * 0.1
    rec.close()


def test_restart_appends_and_cuts_a_partial_row(tmp_path):
    path = tmp_path / "trend.csv"
    with TrendRecorder(path) as rec:
        rec.record(0.0, "A", 1.0, 2.0, 3.0, "AUTO", "GOOD", False)
    with open(path, "ab") as f:
        f.write(b"0.1,A,1.0,2.")  # a write cut by a kill
    assert read_trend(path)["A"]["t"] == [0.0]  # the reader ignores it
    with TrendRecorder(path) as rec:
        rec.record(0.2, "A", 1.5, 2.5, 3.5, "MANUAL", "GOOD", True)
    back = read_trend(path)["A"]
    assert back["t"] == [0.0, 0.2] and back["mode"] == ["AUTO", "MANUAL"]
    assert path.read_text().count("t,utc,loop") == 1


def test_wall_clock_and_units_and_time_continued_across_a_restart(tmp_path):
    """A real-time run writes each scan's UTC time and the loop's units; the next run that
    appends continues ``t`` by the wall-clock gap instead of starting at 0 again."""
    path = tmp_path / "trend.csv"
    with TrendRecorder(path) as rec:
        rec.record(0.0, "A", 1.0, 2.0, 3.0, "AUTO", "GOOD", False,
                   utc="2026-12-20T10:00:00.000Z", pv_unit="degC", op_unit="%")
        rec.record(0.5, "A", 1.0, 2.0, 3.0, "AUTO", "GOOD", False,
                   utc="2026-12-20T10:00:00.500Z", pv_unit="degC", op_unit="%")
    with TrendRecorder(path) as rec:                 # 10 s later, t restarts at 0
        rec.record(0.0, "A", 1.0, 2.0, 3.0, "AUTO", "GOOD", False,
                   utc="2026-12-20T10:00:10.500Z", pv_unit="degC", op_unit="%")
        rec.record(0.1, "A", 1.0, 2.0, 3.0, "AUTO", "GOOD", False,
                   utc="2026-12-20T10:00:10.600Z", pv_unit="degC", op_unit="%")
    a = read_trend(path)["A"]
    assert a["t"] == pytest.approx([0.0, 0.5, 10.5, 10.6])
    assert a["utc"][2] == "2026-12-20T10:00:10.500Z"
    assert a["pv_unit"] == ["degC"] * 4 and a["op_unit"] == ["%"] * 4
    assert path.read_text().splitlines()[1] == "0.0,2026-12-20T10:00:00.000Z,A,1.0,2.0,3.0," \
                                               "AUTO,GOOD,0,,degC,%"
    with pytest.raises(ValueError, match="unit"):
        TrendRecorder(tmp_path / "u.csv").record(0.0, "A", 1, 2, 3, "AUTO", "GOOD", False,
                                                 pv_unit="m3,h")


def test_a_trend_of_the_first_format_is_still_read(tmp_path):
    old = tmp_path / "old.csv"
    old.write_text("t,loop,sp,pv,op,mode,quality,limited\n0.0,A,1.0,2.0,3.0,AUTO,GOOD,0\n")
    a = read_trend(old)["A"]
    assert a["t"] == [0.0] and a["utc"] == [""] and a["pv_unit"] == [""]
    assert a["fallback"] == [""]


def test_new_run_or_foreign_file_rotates_the_old_one_away(tmp_path):
    path = tmp_path / "trend.csv"
    with TrendRecorder(path) as rec:
        rec.record(0.0, "A", 1.0, 2.0, 3.0, "AUTO", "GOOD", False)
    with TrendRecorder(path, append=False) as rec:
        rec.record(5.0, "B", 1.0, 2.0, 3.0, "AUTO", "GOOD", False)
    assert list(read_trend(path)) == ["B"]
    assert list(read_trend(tmp_path / "trend.csv.1")) == ["A"]
    path.write_text("something else\n")
    with TrendRecorder(path) as rec:
        rec.record(9.0, "C", 1.0, 2.0, 3.0, "AUTO", "GOOD", False)
    assert list(read_trend(path)) == ["C"]
    assert (tmp_path / "trend.csv.1").read_text() == "something else\n"
    assert list(read_trend(tmp_path / "trend.csv.2")) == ["A"]


@pytest.mark.parametrize("loop, mode, quality, what", [
    ("TIC,1", "AUTO", "GOOD", "loop name"),
    ("", "AUTO", "GOOD", "loop name"),
    ("A", 'AU"TO', "GOOD", "mode"),
    ("A", "AUTO", "GO\nOD", "quality"),
])
def test_unsafe_names_are_refused(tmp_path, loop, mode, quality, what):
    with TrendRecorder(tmp_path / "t.csv") as rec:
        with pytest.raises(ValueError, match=what):
            rec.record(0.0, loop, 1.0, 2.0, 3.0, mode, quality, False)


@pytest.mark.parametrize("kwargs, name", [
    ({"max_bytes": -1}, "max_bytes"),
    ({"max_bytes": 10}, "max_bytes"),
    ({"max_bytes": 1000, "backups": 0}, "backups"),
    ({"buffer_bytes": 1.5}, "buffer_bytes"),
    ({"flush_every_s": 0.0}, "flush_every_s"),
])
def test_bad_parameters(tmp_path, kwargs, name):
    with pytest.raises(ValueError, match=name):
        TrendRecorder(tmp_path / "t.csv", **kwargs)


def test_read_errors_name_the_file_and_line(tmp_path):
    with pytest.raises(FileNotFoundError):
        read_trend(tmp_path / "missing.csv")
    bad = tmp_path / "bad.csv"
    bad.write_text("t,loop,sp,pv\n0,A,1,2\n")
    with pytest.raises(ValueError, match=r"missing column\(s\) op, mode, quality, limited"):
        read_trend(bad)
    bad.write_text(HEADER + "0.0,,A,1.0,2.0,3.0,AUTO,GOOD,0,,,\n0.1,,A,x,2.0,3.0,AUTO,GOOD,0,,,\n")
    with pytest.raises(ValueError, match=r"bad.csv:3"):
        read_trend(bad)
    bad.write_text(HEADER + "0.0,A,1.0,2.0,AUTO,GOOD,0\n")
    with pytest.raises(ValueError, match=r"bad.csv:2: expected 12 fields"):
        read_trend(bad)
    bad.write_text(HEADER + "0.0,,A,1.0,2.0,3.0,AUTO,GOOD,yes,,,\n")
    with pytest.raises(ValueError, match="limited"):
        read_trend(bad)


def test_columns_may_come_in_another_order_with_extras(tmp_path):
    path = tmp_path / "other.csv"
    path.write_text("loop,t,extra,op,pv,sp,limited,quality,mode\n"
                    "A,0.5,zz,3.0,2.0,1.0,1,GOOD,AUTO\n")
    a = read_trend(path)["A"]
    assert (a["t"], a["sp"], a["pv"], a["op"], a["limited"]) == ([0.5], [1.0], [2.0], [3.0],
                                                                 [True])


# -- smcrt plot ----------------------------------------------------------------------------

def _plot(argv: list[str]) -> int:
    """``smcrt plot ARGV`` through the command module's own ``register`` and ``func``."""
    import argparse

    from runtime.cli import plot

    parser = argparse.ArgumentParser(prog="smcrt")
    plot.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["plot", *argv])
    return args.func(args)


def png_size(path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def test_plot_writes_a_png_per_loop_layout(tmp_path, capsys):
    path = tmp_path / "trend.csv"
    with TrendRecorder(path) as rec:
        scenario(rec)
    assert _plot([str(path), "--dpi", "50"]) == 0
    out = tmp_path / "trend.png"
    assert capsys.readouterr().out.strip() == str(out)
    w, h = png_size(out)
    assert (w, h) == (500, 2 * 210)  # 10 in x 4.2 in per loop at 50 dpi, two loops
    assert _plot([str(path), "--loop", "LIC-2", "--out", str(tmp_path / "one.png"),
                  "--dpi", "50"]) == 0
    assert png_size(tmp_path / "one.png") == (500, 210)


def test_plot_axes_carry_the_units_and_the_wall_clock(tmp_path):
    from runtime.cli.plot import figure
    path = tmp_path / "trend.csv"
    with TrendRecorder(path) as rec:
        for k in range(20):
            rec.record(k * 0.5, "TIC1", 50.0, 49.0 + k / 10, 30.0, "AUTO", "GOOD", False,
                       utc=f"2026-12-20T10:00:{k // 2:02d}.{5 * (k % 2)}00Z", pv_unit="degC",
                       op_unit="%")
        rec.record(0.0, "LIC2", 1.0, 1.0, 1.0, "AUTO", "GOOD", False)   # lockstep-like
    axes = figure(read_trend(path)).axes
    assert [a.get_ylabel() for a in axes] == ["SP, PV (degC)", "OP (%)",
                                              "SP, PV (no unit configured)",
                                              "OP (no unit configured)"]
    assert axes[1].get_xlabel() == "UTC"
    assert axes[3].get_xlabel() == "t (s), scan time of a lockstep run"
    assert _plot([str(path), "--dpi", "50"]) == 0


def test_plot_of_a_bump_test_record_overlays_the_identified_model(tmp_path, capsys):
    """A step record of a known FOPTD plant (K 2, tau 8 s, theta 3 s, a little noise): the
    plot's dashed line is the identified model's step response, close to the record."""
    from runtime.cli.plot import step_figure
    from runtime.identify import identify, load_step_csv, step_response
    from runtime.models import FOPTD
    rng = np.random.default_rng(1)
    t = np.arange(0.0, 80.0, 0.2)
    u = np.where(t >= 10.0, 15.0, 10.0)
    y = 40.0 + step_response(FOPTD(2.0, 8.0, 3.0), t, 10.0, 5.0) + rng.normal(0, 0.02, t.size)
    rec = tmp_path / "step.csv"
    rec.write_text("t,u,y\n" + "".join(f"{float(a)!r},{float(b)!r},{float(c)!r}\n"
                                        for a, b, c in zip(t, u, y)))
    assert _plot([str(rec), "--dpi", "50"]) == 0
    assert capsys.readouterr().out.strip() == str(tmp_path / "step.png")
    assert png_size(tmp_path / "step.png") == (500, 210)
    fit = identify(*load_step_csv(rec), "foptd")
    top = step_figure(t, u, y, fit).axes[0]
    data, model = top.get_lines()[0], top.get_lines()[1]
    assert model.get_linestyle() == "--" and model.get_label().startswith("foptd: K 2")
    gap = np.abs(np.asarray(model.get_ydata()) - np.asarray(data.get_ydata()))
    assert gap.max() < 0.2                             # the fit lies on the record
    flat = tmp_path / "flat.csv"
    flat.write_text("t,u,y\n0,1,1\n1,1,1\n2,1,1\n")
    assert _plot([str(flat)]) == 2
    assert "no model fits this step record" in capsys.readouterr().err


def test_plot_includes_rotated_files(tmp_path):
    path = tmp_path / "trend.csv"
    with TrendRecorder(path, max_bytes=3000, backups=20) as rec:
        scenario(rec, n=60)
    assert _plot([str(path), "--all-files", "--dpi", "30"]) == 0
    assert png_size(tmp_path / "trend.png")[0] == 300


@pytest.mark.parametrize("content, message", [
    (None, "no such trend file"),
    ("t,loop,sp,pv\n0,A,1,2\n", "missing column"),
    (HEADER, "no rows"),
    ("\x00\x01garbage", "not a readable trend"),
])
def test_plot_refuses_bad_input_with_exit_2(tmp_path, capsys, content, message):
    path = tmp_path / "trend.csv"
    if content is not None:
        path.write_text(content)
    assert _plot([str(path)]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "trend.png").exists()


def test_plot_unknown_loop_lists_the_loops(tmp_path, capsys):
    path = tmp_path / "trend.csv"
    with TrendRecorder(path) as rec:
        scenario(rec, n=5)
    assert _plot([str(path), "--loop", "NOPE"]) == 2
    err = capsys.readouterr().err
    assert "NOPE" in err and "TIC101" in err and "LIC-2" in err


def test_plot_through_smcrt_main(tmp_path):
    from runtime.cli import main as cli

    path = tmp_path / "trend.csv"
    with TrendRecorder(path) as rec:
        scenario(rec, n=20)
    assert cli.main(["plot", str(path), "--out", str(tmp_path / "m.png"), "--dpi", "40"]) == 0
    assert png_size(tmp_path / "m.png") == (400, 2 * 168)
