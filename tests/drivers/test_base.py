"""The Driver base class: never raises into the scan, staleness on the injected clock,
quality of writes, statistics."""

from __future__ import annotations

import math

import pytest

from drivers.base import (
    AnalogInput,
    AnalogOutput,
    Driver,
    DriverInitializationError,
    DriverOperationError,
    DriverStats,
    DriverTimeoutError,
    PointFault,
    Quality,
    Raw,
    Reason,
)
from drivers.scaling import linear, milliamp
from tests.drivers.helpers import FakeClock


class TableDriver(Driver):
    """A driver whose 'device' is a dict: the smallest real implementation of the hooks."""

    kind = "table"

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.raw_in: dict = {}
        self.written: dict = {}
        self.fail_with: BaseException | None = None
        self.write_faults: dict = {}

    def _read_raw(self, names, budget):
        if self.fail_with is not None:
            raise self.fail_with
        return {n: self.raw_in[n] for n in names if n in self.raw_in}

    def _write_raw(self, raws, budget):
        if self.fail_with is not None:
            raise self.fail_with
        self.written.update({n: r for n, r in raws.items() if n not in self.write_faults})
        return {n: f for n, f in self.write_faults.items() if n in raws}


def make(clock=None):
    d = TableDriver(
        [
            AnalogInput("level", linear(0, 27648, 0.0, 100.0), max_age=2.0),
            AnalogInput("flow", milliamp(0.0, 50.0)),
        ],
        [AnalogOutput("valve", linear(0, 27648, 0.0, 100.0), safe_value=0.0), AnalogOutput("pump")],
        clock=clock or FakeClock(),
    )
    return d.open()


def test_good_scaled_reading():
    clock = FakeClock(5.0)
    d = make(clock)
    d.raw_in = {"level": Raw(13824, 5.0), "flow": Raw(12.0, 5.0)}
    s = d.read_inputs()
    assert s["level"].value == pytest.approx(50.0) and s["level"].quality is Quality.GOOD
    assert s["flow"].value == pytest.approx(25.0) and s["flow"].good
    assert s["level"].timestamp == 5.0


def test_staleness_follows_injected_clock():
    clock = FakeClock(10.0)
    d = make(clock)
    d.raw_in = {"level": Raw(27648, 10.0), "flow": Raw(4.0, 10.0)}
    assert d.read_inputs()["level"].quality is Quality.GOOD
    clock.t = 12.0  # exactly max_age: still fresh
    assert d.read_inputs()["level"].quality is Quality.GOOD
    clock.t = 12.001
    s = d.read_inputs()
    assert s["level"].quality is Quality.STALE and s["level"].reason is Reason.STALE
    assert s["level"].value == pytest.approx(100.0) and s["level"].timestamp == 10.0
    assert s["flow"].quality is Quality.GOOD  # no max_age: never stale


def test_faults_missing_and_sensor_failure():
    d = make()
    d.raw_in = {"level": PointFault(Reason.EXCEPTION_RESPONSE, "code 2"), "flow": Raw(2.0, 100.0)}
    s = d.read_inputs()
    assert s["level"].quality is Quality.BAD and s["level"].reason is Reason.EXCEPTION_RESPONSE
    assert math.isnan(s["level"].value)
    assert s["flow"].reason is Reason.SENSOR_FAILURE
    d.raw_in = {}
    assert d.read_inputs()["flow"].reason is Reason.NO_DATA


@pytest.mark.parametrize(
    "exc, reason",
    [
        (DriverTimeoutError("slow"), Reason.TIMEOUT),
        (DriverOperationError("x", Reason.MALFORMED_REPLY), Reason.MALFORMED_REPLY),
        (ZeroDivisionError("bug"), Reason.DRIVER_ERROR),
        (OSError("reset"), Reason.DRIVER_ERROR),
    ],
)
def test_exceptions_never_escape(exc, reason):
    d = make()
    d.fail_with = exc
    s = d.read_inputs()
    assert {x.reason for x in s.values()} == {reason}
    assert all(x.quality is Quality.BAD for x in s.values())
    w = d.write_outputs({"valve": 10.0})
    assert w["valve"].quality is Quality.BAD and w["valve"].reason is reason
    assert d.stats.errors == 2
    assert d.stats.errors_by_reason[reason.name] == 2
    assert d.stats.timeouts == (2 if reason is Reason.TIMEOUT else 0)


def test_timeout_error_is_a_builtin_timeout():
    assert issubclass(DriverTimeoutError, TimeoutError)
    assert issubclass(DriverTimeoutError, DriverOperationError)


def test_writes_clamped_invalid_unknown():
    d = make()
    w = d.write_outputs({"valve": 150.0, "pump": 3.0, "nope": 1.0, "valve2": math.nan})
    assert w["valve"].quality is Quality.OUT_OF_RANGE and w["valve"].reason is Reason.CLAMPED
    assert w["valve"].value == 100.0 and d.written["valve"] == 27648.0
    assert w["pump"].good and d.written["pump"] == 3.0
    assert w["nope"].reason is Reason.UNKNOWN_POINT
    assert w["valve2"].reason is Reason.UNKNOWN_POINT
    w = d.write_outputs({"pump": math.inf})
    assert w["pump"].reason is Reason.INVALID_VALUE and d.written["pump"] == 3.0


def test_write_faults_reported_per_point():
    d = make()
    d.write_faults = {"pump": PointFault(Reason.TIMEOUT)}
    w = d.write_outputs({"valve": 10.0, "pump": 1.0})
    assert w["valve"].good and w["pump"].reason is Reason.TIMEOUT


def test_safe_state_writes_only_outputs_with_safe_value():
    d = make()
    d.write_outputs({"valve": 60.0, "pump": 5.0})
    res = d.write_safe_state()
    assert set(res) == {"valve"} and d.written == {"valve": 0.0, "pump": 5.0}


def test_not_open_and_close():
    d = TableDriver([AnalogInput("a")], [AnalogOutput("b")])
    assert d.read_inputs()["a"].reason is Reason.NOT_OPEN
    assert d.write_outputs({"b": 1.0})["b"].reason is Reason.NOT_OPEN
    with d:
        d.raw_in = {"a": Raw(1.0, 0.0)}
        assert d.read_inputs()["a"].good
    assert not d.is_open


def test_open_wraps_unexpected_errors():
    class Broken(TableDriver):
        def _open(self):
            raise OSError("no such device")

    with pytest.raises(DriverInitializationError, match="no such device"):
        Broken([AnalogInput("a")]).open()


def test_point_validation():
    with pytest.raises(ValueError, match="duplicate"):
        TableDriver([AnalogInput("a"), AnalogInput("a")])
    with pytest.raises(ValueError, match="both input and output"):
        TableDriver([AnalogInput("a")], [AnalogOutput("a")])
    with pytest.raises(ValueError, match="max_age"):
        AnalogInput("a", max_age=0.0)
    with pytest.raises(ValueError, match="name"):
        AnalogOutput("")
    with pytest.raises(ValueError, match="safe_value"):
        AnalogOutput("x", safe_value=math.nan)


def test_stats_percentiles_bounded_ring():
    st = DriverStats(ring=100)
    assert math.isnan(st.latency_percentile(0.5))
    for i in range(1, 1001):  # only the last 100 (901..1000) remain
        st.record_request(i / 1000.0)
    assert st.requests == 1000
    assert st.latency_percentile(0.5) == pytest.approx(0.950)
    assert st.latency_percentile(0.99) == pytest.approx(0.999)
    assert st.latency_percentile(0.0) == pytest.approx(0.901)
    snap = st.snapshot()
    assert snap["latency_p99"] == pytest.approx(0.999) and snap["requests"] == 1000


def test_an_equal_identity_scaling_takes_the_shared_fast_path_object():
    """Identity(-inf, inf) written out (a config without scaling, a hand-built point) is the
    IDENTITY object the read and write fast paths test for; a bounded or clamping one stays."""
    from drivers.base import AnalogInput, AnalogOutput
    from drivers.scaling import IDENTITY, Identity

    assert AnalogInput("a", scaling=Identity()).scaling is IDENTITY
    assert AnalogOutput("b", scaling=Identity(-math.inf, math.inf)).scaling is IDENTITY
    bounded = Identity(0.0, 100.0)
    assert AnalogInput("c", scaling=bounded).scaling is bounded
    clamping = Identity(clamp=True)
    assert AnalogOutput("d", scaling=clamping).scaling is clamping


class SlowFloatDriver(TableDriver):
    """A hook that answers plain floats (a simulated device's own mapping) and whose read
    takes ``read_s`` of the injected clock."""

    read_s = 0.0

    def _read_raw(self, names, budget):
        values = super()._read_raw(names, budget)
        self.clock.t += self.read_s
        return values


def test_a_plain_float_is_acquired_when_the_read_began():
    clock = FakeClock(20.0)
    d = SlowFloatDriver([AnalogInput("level", linear(0, 27648, 0.0, 100.0), max_age=2.0),
                         AnalogInput("flow")], clock=clock).open()
    d.raw_in = {"level": 13824.0, "flow": 7.5, "other": "not one of its inputs"}
    d.read_s = 1.5
    s = d.read_inputs()
    assert s["level"] == (pytest.approx(50.0), Quality.GOOD, Reason.NONE, 20.0)
    assert s["flow"] == (7.5, Quality.GOOD, Reason.NONE, 21.5 - 1.5) and set(s) == {"level", "flow"}
    d.read_s = 2.5  # the value is older than max_age once the read returns
    s = d.read_inputs()
    assert s["level"].quality is Quality.STALE and s["level"].timestamp == 21.5
    assert s["flow"].good  # no max_age


def test_other_numbers_and_pairs_become_floats_and_garbage_fails_the_read():
    clock = FakeClock(3.0)
    d = SlowFloatDriver([AnalogInput("a"), AnalogInput("b"), AnalogInput("c")], clock=clock).open()
    d.raw_in = {"a": 4, "b": (5, 1), "c": None}
    s = d.read_inputs()
    assert type(s["a"].value) is float and s["a"] == (4.0, Quality.GOOD, Reason.NONE, 3.0)
    assert type(s["b"].value) is float and s["b"] == (5.0, Quality.GOOD, Reason.NONE, 1.0)
    assert s["c"].quality is Quality.BAD and s["c"].reason is Reason.NO_DATA
    d.raw_in = {"a": 1.0, "b": "12 V", "c": 2.0}
    s = d.read_inputs()
    assert {x.reason for x in s.values()} == {Reason.DRIVER_ERROR}
    assert d.stats.last_error.endswith("could not convert string to float: '12 V'")
    assert d.last_samples() == s


def test_the_values_written_are_not_changed_and_a_failed_write_is_not_held():
    d = make()
    values = {"pump": 2.0, "valve": 150.0, "nope": 1.0, "pump2": 3.0}
    w = d.write_outputs(values)
    assert values == {"pump": 2.0, "valve": 150.0, "nope": 1.0, "pump2": 3.0}
    assert d.written == {"pump": 2.0, "valve": 27648.0}  # raw values, the unknown names not sent
    assert list(w) == list(values)  # the results in the order asked
    assert d.write_stop_state().held == {}  # no output holds on stop
    hold = TableDriver([], [AnalogOutput("p", on_stop="hold"), AnalogOutput("q", on_stop="hold")],
                       clock=FakeClock()).open()
    assert hold.write_stop_state().held == {"p": None, "q": None}
    hold.write_outputs({"p": 1.0, "q": 2.0})
    hold.write_faults = {"p": PointFault(Reason.TIMEOUT)}
    w = hold.write_outputs({"p": 5.0, "q": math.nan})
    assert w["p"].reason is Reason.TIMEOUT and w["q"].reason is Reason.INVALID_VALUE
    assert hold.write_stop_state().held == {"p": 1.0, "q": 2.0}
    hold.write_faults = {}
    hold.write_outputs({"p": 6.0})
    assert hold.write_stop_state().held == {"p": 6.0, "q": 2.0}
