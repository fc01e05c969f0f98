"""The three test cases of the paper's Section 4, and the controllers compared in each.

Time is in the paper's "units of time" (UT), used unchanged as seconds. All signals are
deviation variables starting at rest. Sizes of steps and loads are in PV units for the set
point and in OP units for the load (the load enters at the plant input, added to the
controller output before the dead time, :class:`sim_plant.plants.LTIPlant`).

Choices the paper leaves open (argued in ``docs/paper-reproduction.md``):

* Case 4.1's load: the paper gives the time (t = 100 UT) but not the size. We use +0.1, the
  10 % magnitude of case 4.3's load relative to the same unit set-point step (case 4.2 uses
  5 % against a 10 % step).
* Case 4.2's "10 %" set-point step and "5 %" load are read as fractions of a unit span:
  0.1 PV units and 0.05 OP units (plant gain 1).
* Case 4.3's "20 % time delay modelling error" is read as the true plant's dead time being
  20 % longer than the nominal plant's: 24 UT instead of 20 in eq 40, the controllers keeping
  eq 41 (20.64 UT). The longer true delay is the destabilising direction for a predictor.
* Run lengths: 200 UT (4.1, load at 100), 800 UT (4.2, load at 400), 600 UT (4.3, load at 70).
  Case 4.3 needs the long run: with a 24 UT dead time both loops oscillate (period about
  20-25 UT) with an envelope that changes slowly, and whether it grows (MM99) or decays (SPSMC)
  shows only after several hundred UT (it is judged on the last two quarters of the load
  window, 70-600 UT).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from runtime.models import FOPTD, IFOPTD, ProcessModel
from sim_plant.plants import PAPER_PLANTS, TransferFunction

EQ37 = FOPTD(1.0, 1.3, 5.68)
EQ39 = FOPTD(1.0, 1.3, 10.68)
EQ41 = IFOPTD(1.0, 1.28, 20.64)

DEAD_TIME_ERROR = 0.20
"""Case 4.3's modelling error: the true plant's dead time is ``(1 + 0.20) x 20 = 24`` UT."""


@dataclass(frozen=True)
class CaseProfile:
    """One closed-loop experiment: a set-point step at ``t = 0``, then a load step.

    Attributes:
        key: ``"nominal"`` or ``"dead_time_error"``.
        title: human description.
        plant_key: which entry of :data:`sim_plant.plants.PAPER_PLANTS` is the true plant.
        plant: the true plant simulated (eq 36/38/40, or eq 40 with a longer dead time).
        sp_step: set-point step at ``t = 0``, PV units.
        load_time: time of the load step, s (UT).
        load_step: load added at the plant input from ``load_time`` on, OP units.
        t_end: run length, s (UT).
        figures: paper figures this scenario reproduces.
    """

    key: str
    title: str
    plant_key: str
    plant: TransferFunction
    sp_step: float
    load_time: float
    load_step: float
    t_end: float
    figures: tuple[str, ...] = ()

    def to_dict(self) -> dict:
        return {
            "key": self.key, "title": self.title, "plant": self.plant_key,
            "plant_dead_time": self.plant.dead_time, "sp_step": self.sp_step,
            "load_time": self.load_time, "load_step": self.load_step, "t_end": self.t_end,
            "figures": list(self.figures),
        }


@dataclass(frozen=True)
class Comparison:
    """One controller of a case: a law, the model it is built on and where its tuning comes from.

    ``tuning`` is ``"table"`` (the value printed in the paper's table, ``printed``: paper
    symbol -> value, mapped to the law's keywords by :mod:`runtime.paper.controllers`) or
    ``"equations"`` (``runtime.tuning.tune(law, model)``).
    """

    label: str
    law: str
    tuning: str
    model: ProcessModel
    model_source: str
    table: str = ""
    printed: dict[str, float] = field(default_factory=dict)
    error_reading: str | None = None
    note: str = ""

    @property
    def key(self) -> str:
        parts = [self.law, self.tuning] + ([self.error_reading] if self.error_reading else [])
        return "-".join(parts)

    @property
    def display(self) -> str:
        extra = [self.tuning] + ([self.error_reading] if self.error_reading else [])
        return f"{self.label} ({', '.join(extra)})"


@dataclass(frozen=True)
class Case:
    """A section of the paper: true plant, reduced model, controllers and scenarios."""

    key: str
    title: str
    plant_key: str
    plant_equation: str
    model: ProcessModel
    model_equation: str
    comparisons: tuple[Comparison, ...]
    scenarios: tuple[CaseProfile, ...]
    table: str
    claims: tuple[str, ...]


# Printed values of the baselines' columns (Tables 1-3), in the paper's symbols. The paper's
# own laws' columns come from runtime.tuning.paper.PAPER_TABLES.
TABLE1_SMC = {"lambda0": 0.19, "lambda1": 0.87, "KD": 0.21, "delta": 0.70}
TABLE1_IMC = {"tau_m": 1.5, "Km": 1.0, "tau_f": 1.8}
TABLE2_DTC = {"Kc": 0.07, "Ti": 1.5, "Td": 5.25}
TABLE3_MM99 = {"Tr": 2.4, "Kr": 0.417, "Ko": 0.027, "Td": 10.56}


def _both_readings(label, law, model, source, table, printed=None):
    out = []
    for reading in ("predictor", "literal"):
        out.append(Comparison(label, law, "table", model, source, table, printed or {}, reading))
    out.append(Comparison(label, law, "equations", model, source, "", {}, "predictor"))
    out.append(Comparison(label, law, "equations", model, source, "", {}, "literal"))
    return out


def _pair(label, law, model, source, table, printed, note_table="", note_eq=""):
    return [Comparison(label, law, "table", model, source, table, printed, None, note_table),
            Comparison(label, law, "equations", model, source, "", {}, None, note_eq)]


def _case41() -> Case:
    imc_model = FOPTD(TABLE1_IMC["Km"], TABLE1_IMC["tau_m"], EQ37.dead_time)
    comps = (
        *_both_readings("IM-SMC", "imsmc", EQ37, "eq 37", "Table 1"),
        *_pair("IMC", "imc", EQ37, "eq 37", "Table 1", TABLE1_IMC,
               note_table="Table 1's IMC model has tau_m = 1.5 (not eq 37's 1.3); its dead "
                          "time is not printed, eq 37's 5.68 is used"),
        *_pair("SMC", "smc", EQ37, "eq 37", "Table 1", TABLE1_SMC),
    )
    # the IMC table run is built on its own model; record that on the comparison
    comps = tuple(replace(c, model=imc_model, model_source="Table 1 (tau_m 1.5) + eq 37 t0m")
                  if c.law == "imc" and c.tuning == "table" else c for c in comps)
    return Case(
        key="4.1", title="IM-SMC vs IMC vs SMC", plant_key="eq36", plant_equation="eq 36",
        model=EQ37, model_equation="eq 37", comparisons=comps, table="Table 1",
        scenarios=(CaseProfile("nominal", "unit SP step at 0, +0.1 load at 100", "eq36",
                               PAPER_PLANTS["eq36"], 1.0, 100.0, 0.1, 200.0,
                               ("Fig. 6", "Fig. 7")),),
        claims=("IM-SMC and IMC present very close behaviour",
                "SMC is slower and oscillatory, with a higher overshoot"),
    )


def _case42() -> Case:
    comps = (
        *_pair("TDSMC", "tdsmc", EQ39, "eq 39", "Table 2", {}),
        *_pair("DTC", "smith_pid", EQ39, "eq 39", "Table 2", TABLE2_DTC,
               note_table="Smith predictor on eq 39 with Table 2's series PID"),
    )
    return Case(
        key="4.2", title="TDSMC vs DTC (Smith predictor + Dahlin PID)", plant_key="eq38",
        plant_equation="eq 38", model=EQ39, model_equation="eq 39", comparisons=comps,
        table="Table 2",
        scenarios=(CaseProfile("nominal", "0.1 SP step at 0, +0.05 load at 400", "eq38",
                               PAPER_PLANTS["eq38"], 0.1, 400.0, 0.05, 800.0,
                               ("Fig. 8", "Fig. 9")),),
        claims=("both set-point responses are overdamped",
                "TDSMC is faster than DTC on the set-point step",
                "TDSMC rejects the load better than DTC"),
    )


def _case43() -> Case:
    comps = (
        *_both_readings("SPSMC", "spsmc", EQ41, "eq 41", "Table 3"),
        *_pair("MM99", "mm99", EQ41, "eq 41", "Table 3", TABLE3_MM99),
    )
    nominal = PAPER_PLANTS["eq40"]
    longer = replace(nominal, dead_time=nominal.dead_time * (1.0 + DEAD_TIME_ERROR))
    return Case(
        key="4.3", title="SPSMC vs MM99 (integrating plant)", plant_key="eq40",
        plant_equation="eq 40", model=EQ41, model_equation="eq 41", comparisons=comps,
        table="Table 3",
        scenarios=(
            CaseProfile("nominal", "unit SP step at 0, -0.1 load at 70", "eq40", nominal,
                        1.0, 70.0, -0.1, 600.0, ("Fig. 10",)),
            CaseProfile("dead_time_error",
                        f"as nominal, true dead time {longer.dead_time:g} "
                        f"(+{DEAD_TIME_ERROR:.0%}) with the model kept at eq 41",
                        "eq40", longer, 1.0, 70.0, -0.1, 600.0, ("Fig. 11",)),
        ),
        claims=("SPSMC performs well in the nominal case",
                "MM99 becomes unstable with a +20 % dead-time error",
                "SPSMC stays stable with a +20 % dead-time error"),
    )


def paper_cases() -> tuple[Case, ...]:
    """The three cases of Section 4, in order."""
    return (_case41(), _case42(), _case43())


__all__ = ["Case", "CaseProfile", "Comparison", "DEAD_TIME_ERROR", "EQ37", "EQ39", "EQ41",
           "TABLE1_IMC", "TABLE1_SMC", "TABLE2_DTC", "TABLE3_MM99", "paper_cases"]
