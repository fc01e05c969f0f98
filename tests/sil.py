"""Build small lockstep SIL setups for runtime tests: executive + sim driver + simulated plant."""

from __future__ import annotations

from dataclasses import dataclass

from drivers.base import AnalogInput, AnalogOutput
from sim_plant.driver import SimDriver
from runtime.block import LawSpec, LoopBlock, LoopConfig
from runtime.clock import Clock, VirtualClock
from runtime.models import FOPTD
from runtime.scan import Executive, LoopBinding
from sim_plant.device import Channel, PlantDevice
from sim_plant.plants import PAPER_PLANTS, TransferFunction

IMSMC_41 = LawSpec("imsmc", FOPTD(1.0, 1.3, 5.68), dict(lam=0.10, kd=0.90, delta=0.69))


class FaultyDevice:
    """Wraps a device to inject sensor faults: ``value`` overrides, ``None`` gives no value."""

    def __init__(self, device):
        self.device = device
        self.override: dict[str, float | None] = {}
        # passed through as the device's own bound methods (no wrapper frame per scan)
        self.advance_to = device.advance_to
        self.write = device.write

    def read(self, names):
        v = self.device.read(names)
        if self.override:
            v.update({k: o for k, o in self.override.items() if k in v})
        return v


@dataclass
class Rig:
    executive: Executive
    block: LoopBlock
    device: FaultyDevice
    plant: PlantDevice
    driver: SimDriver
    trend: list

    def run(self, seconds: float):
        self.executive.run(duration=seconds, open_drivers=False)


def rig(config: LoopConfig | None = None, law: LawSpec = IMSMC_41, period: float = 0.05,
        plant: TransferFunction = PAPER_PLANTS["eq36"], load=None, clock: Clock | None = None,
        max_age: float | None = None, u0: float = 0.0, y0: float = 0.0, **exec_kw) -> Rig:
    clock = clock or VirtualClock()
    config = config or LoopConfig("tic1", op_low=-2.0, op_high=3.0, initial_mode="auto",
                                  initial_sp=1.0)
    plant_dev = PlantDevice([Channel(plant, "u", "y", u0=u0, y0=y0, load=load)], period)
    dev = FaultyDevice(plant_dev)
    drv = SimDriver(dev, [AnalogInput("y", max_age=max_age)], [AnalogOutput("u", safe_value=0.0)],
                    clock=clock.now_s)
    drv.open()
    block = LoopBlock(config, law, period)
    trend: list = []

    def record(ex, t):
        b = block
        # the members' values (``_value_``: an attribute; ``.value`` is a property, about
        # 0.16 us each per scan in bench/sil.py's figures)
        trend.append((t, b.sp, b.pv, b.op, b.mode._value_, b.pv_quality._value_, b.limited))

    ex = Executive(period, {"sim": drv}, [LoopBinding(block, "y", "u")], clock=clock,
                   housekeeping=[record], **exec_kw)
    return Rig(ex, block, dev, plant_dev, drv, trend)
