"""Acceptance: the runtime process and the simulator process over a real SocketCAN ``vcan0``,
case 4.2 of the paper (eq 38 plant, TDSMC with Table 2's tuning) in lockstep, giving the same
trend and metrics as the in-process run through ``sim_plant/driver.py``.

Marked ``vcan``: natively where vcan0 exists, otherwise inside the QEMU guest (no loopback, no
network: CAN only), otherwise skipped. Kept lean for the guest, where Python runs ~18x slower:
no scipy (the plant is the exact modal form of eq 38, tests/sil_wire/modal.py), 400 scans.
Both CAN lockstep protocol versions: 1 (classic frames: u, tick, y, ack) and 2 (tick and ack
embedded: two 16-byte CAN FD frames per scan, the socket opened with ``fd=True``; vcan's MTU is
CANFD_MTU by default).
"""

from __future__ import annotations

import pytest

from tests.sil_wire.rig import (
    TDSMC_42,
    SimProcess,
    assert_same_trend,
    can_io,
    can_runtime,
    loop_config,
    sim_runtime,
)

pytestmark = pytest.mark.vcan

SECONDS = 40.0  # 400 scans at Ts = 0.1: dead time 10 s plus the closed-loop response
SP = 0.1  # case 4.2: a 10 % set-point step at t = 0


def _metrics(trend):
    """IAE and overshoot (runtime.metrics) of the set-point step, and the final PV."""
    from runtime.metrics import iae, overshoot

    t = [row[0] for row in trend]
    pv = [row[2] for row in trend]
    return {"iae": iae(t, [SP - y for y in pv]), "overshoot": overshoot(pv, 0.0, SP), "final": pv[-1]}


@pytest.mark.parametrize("embed", [False, True], ids=["v1", "v2"])
def test_case_42_tdsmc_over_vcan0_between_two_processes(tmp_path, embed):
    io = can_io("socketcan", "vcan0", timeout=10.0, embed=embed)  # generous: the guest is slow
    spec = {"device": {"factory": "tests.sil_wire.modal:eq38_device", "options": {"dt": 0.1}}, "can": io}
    sim = SimProcess(spec, tmp_path / "spec.json", ["--can", "socketcan:vcan0"], timeout=180.0).start()
    try:
        run = can_runtime(io, law=TDSMC_42, config=loop_config(initial_sp=SP))
        try:
            run.run(SECONDS)
        finally:
            run.driver.close()
    finally:
        rc = sim.stop()
    assert rc == 0, sim.stderr

    from tests.sil_wire.modal import eq38_device

    ref = sim_runtime(eq38_device(0.1), law=TDSMC_42, config=loop_config(initial_sp=SP))
    ref.run(SECONDS)

    assert_same_trend(run.trend, ref.trend, 400)
    got, want = _metrics(run.trend), _metrics(ref.trend)
    assert got == pytest.approx(want, abs=1e-9)
    assert abs(got["final"] - SP) < 0.1 * SP  # the loop tracks the step within the run
