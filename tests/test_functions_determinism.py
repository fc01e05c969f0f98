"""Determinism of the loop functions whose own tests have no rerun (issue 18): the shipped
feedforward and split-range examples rerun in ``smcrt sim`` give the same trend bytes and
figures, and a loop with a control gap and a feedforward term on a plant with a load gives
bit-identical outputs twice (the ratio, override and gain-schedule examples' reruns are in
their own test files)."""

from __future__ import annotations

import json

import pytest

from runtime.feedforward import FeedforwardConfig
from tests.config.cli import EXAMPLES, run_inprocess
from tests.test_functions_every_law import LAWS, Plant, _block, _closed


@pytest.mark.parametrize("example", ["feedforward", "split-range"])
def test_the_example_reruns_bit_identically(capsys, tmp_path, example):
    runs = []
    for i in range(2):
        trend = tmp_path / f"{example}-{i}.csv"
        rc, out, err = run_inprocess(capsys, "sim", str(EXAMPLES / f"{example}.yaml"),
                                     "--out", str(trend), "--json")
        assert rc == 0, err
        runs.append((trend.read_bytes(), json.loads(out)["loops"]))
    assert runs[0][0] == runs[1][0]
    assert runs[0][1] == runs[1][1]
    assert runs[0][0].count(b"\n") > 1000                    # a trend row per loop and scan


def test_a_loop_with_a_gap_and_feedforward_reruns_bit_identically():
    """IM-SMC with a gap of 0.3 and a feedforward term on a load that comes and goes: the PV
    enters and leaves the gap; both runs give the same floats."""
    def run():
        b, plant = _block("imsmc", ff=FeedforwardConfig("d", gain=-0.8, lag=5.0), gap=0.3), \
            Plant(LAWS["imsmc"])
        ops, entered = [], 0
        for load in (0.0, 10.0, 0.0, -6.0):
            o, _ = _closed(b, plant, 300, load=load)
            ops += o
            entered += b.in_gap
        return ops, entered

    (a, ina), (b, inb) = run(), run()
    assert a == b and ina == inb
    assert len(set(a)) > 100                                  # the output did move
