"""One registry entry per law kind: the class found from its key declares everything else
(model kinds, tuning rule, tuning keys); lookups import only the kind asked for; a refused
tuning value carries its key."""

from __future__ import annotations

import subprocess
import sys

import pytest

from runtime.laws import LAWS, TuningError, create_law, known_kinds, law_class
from runtime.laws.imsmc import IMSMC
from runtime.laws.pid import PID
from runtime.laws.smith_pid import SmithPID
from runtime.models import FOPTD, IFOPTD
from runtime.tuning import tune, tuning_options
from tests.config.plugin_law import Proportional, TunedProportional, register

EQ37 = FOPTD(1.0, 1.3, 5.68)
EQ41 = IFOPTD(1.0, 1.28, 20.64)


@pytest.mark.parametrize("kind", list(LAWS))
def test_each_kind_is_one_entry_whose_class_declares_the_rest(kind):
    cls = law_class(kind)
    assert cls.kind == kind
    model = EQ37 if "foptd" in cls.model_kinds else EQ41
    result = tune(kind, model)                  # the rule the class names
    schema = cls.tuning_schema()
    assert set(result.params) <= set(schema.keys)
    assert set(schema.required) <= set(result.params)
    law = create_law(kind, model, 0.1, **result.params)
    assert law.describe()["kind"] == kind


def test_a_lookup_imports_only_the_kind_asked_for():
    code = ("import sys, runtime.laws as L; L.law_class('pid'); "
            "print(sorted(m for m in sys.modules if m.startswith(('runtime.laws.', "
            "'runtime.tuning'))))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       check=True, timeout=60)
    assert r.stdout.split() == ["['runtime.laws.base',", "'runtime.laws.pid']"]


def test_known_kinds_and_unknown_kind():
    assert known_kinds()[:len(LAWS)] == list(LAWS)
    with pytest.raises(ValueError, match="unknown law kind 'nope'; known: imsmc, tdsmc"):
        law_class("nope")


def test_a_class_registered_under_another_kind_is_refused(monkeypatch):
    monkeypatch.setitem(LAWS, "other", "runtime.laws.pid:PID")
    with pytest.raises(ValueError, match="not a ControlLaw with kind = 'other'"):
        law_class("other")


def test_a_law_without_a_tuning_rule(monkeypatch):
    register(monkeypatch, Proportional, TunedProportional)
    with pytest.raises(ValueError, match="no tuning rule for law 'proportional'"):
        tune("proportional", EQ37)
    assert tune("proportional_tuned", FOPTD(-2.0, 1.0, 1.0), speed=0.5).params == {"kp": 0.25}
    assert tuning_options("proportional_tuned") == ("speed",)
    assert Proportional.tuning_schema().keys == ("kp", "bias", "bumpless_time")
    assert Proportional.tuning_schema().required == ("kp",)


@pytest.mark.parametrize("make, path, message, text", [
    (lambda: IMSMC(EQ37, 0.1, lam=-1, kd=0.9, delta=0.7), ("lam",),
     "must be a finite number > 0 (got -1)", "lam (lambda) must be a finite number > 0, got -1"),
    (lambda: PID(EQ37, 0.1, kc=0.2, form="ideal"), ("form",),
     "must be one of 'isa', 'series' (got 'ideal')",
     "form must be one of 'isa', 'series', got 'ideal'"),
    (lambda: PID(EQ37, 0.1, kc=0.2, ti="soon"), ("ti",), "must be a number (got 'soon')",
     "ti must be a number, got 'soon'"),
    (lambda: SmithPID(EQ37, 0.1, kc=0.0), ("kc",), "must be a finite number > 0 (got 0.0)",
     "kc must be a finite number > 0, got 0.0"),
    (lambda: IMSMC(EQ37, 0.1, lam=0.1, kd=0.9, delta=0.7, bumpless_time=0), ("bumpless_time",),
     "must be a finite number > 0 (got 0)", "bumpless_time must be a finite number > 0, got 0"),
])
def test_a_refused_tuning_value_carries_its_key(make, path, message, text):
    with pytest.raises(TuningError) as e:
        make()
    assert (e.value.path, e.value.message, str(e.value)) == (path, message, text)


def test_smith_pid_takes_the_pids_keys():
    assert SmithPID.tuning_schema() == PID.tuning_schema()


def test_a_tuning_rule_refuses_its_options_at_their_key():
    with pytest.raises(TuningError) as e:
        tune("imsmc", EQ37, lam=-2)
    assert e.value.path == ("lam",) and str(e.value) == ("lam (lambda) must be a finite "
                                                         "number > 0, got -2")
    with pytest.raises(TuningError) as e:
        tune("pid", FOPTD(1.0, 1.0, 0.0))       # the default tau_c = theta needs a dead time
    assert e.value.path == ("tau_c",)
    assert tuning_options("imsmc") == ("lam", "kd")
