"""A law kind registered from outside ``runtime/laws`` is validated from its own declaration:
its tuning keys, its model kinds, its tuning rule (or none); every refusal is placed at the
key it concerns, with its line and column."""

from __future__ import annotations

import pytest

from runtime.clock import VirtualClock
from runtime.config import ConfigError, build, load_config
from tests.config.plugin_law import IntegratingOnly, Proportional, TunedProportional, register
from tests.config.test_build_scenario import BASE

TUNING_LINE = 14
"""The line of ``tuning`` in :data:`tests.config.test_build_scenario.BASE`."""


@pytest.fixture(autouse=True)
def plugins(monkeypatch):
    register(monkeypatch, Proportional, IntegratingOnly, TunedProportional)


def config(tmp_path, law="proportional", tuning="{kp: 0.4, bias: 0.1}", extra=""):
    p = tmp_path / "c.yaml"
    text = BASE.replace("law: imsmc", f"law: {law}")
    text = text.replace("tuning: {lam: 0.10, kd: 0.90, delta: 0.69}", f"tuning: {tuning}")
    assert f"law: {law}" in text and f"tuning: {tuning}" in text
    p.write_text(text + extra)
    return p


def issues(path) -> list[tuple[str, int, int, str]]:
    with pytest.raises(ConfigError) as e:
        load_config(path)
    return [(".".join(map(str, i.path)), i.mark.line, i.mark.column, i.message)
            for i in e.value.issues]


def test_a_plugin_law_runs_from_a_config_with_its_own_tuning_keys(tmp_path):
    cfg = load_config(config(tmp_path, tuning="{kp: 0.4, bias: 0.1, bumpless_time: 0.01}"))
    spec = cfg.loops["tic1"]
    assert spec.tuning == {"kp": 0.4, "bias": 0.1, "bumpless_time": 0.01}
    assert set(spec.tuning_sources.values()) == {"config"}
    rt = build(cfg, clock=VirtualClock(), history=True)
    rt.open()
    rt.executive.run(duration=10.0, open_drivers=False)
    h = rt.history.loops["tic1"]
    rows = list(zip(h["sp"], h["pv"], h["op"]))
    assert len(rows) == 200
    assert rows[0][2] == 0.0                    # bumpless start from initial_output
    for sp, pv, op in rows[40:]:                # then the plug-in's law, inside the limits
        assert op == pytest.approx(min(max(0.4 * (sp - pv) + 0.1, -2.0), 3.0), abs=1e-12)
    assert rows[-1][1] > 0.1                    # and it moved the plant


def test_an_unknown_tuning_key_is_refused_at_its_position_with_a_suggestion(tmp_path):
    assert issues(config(tmp_path, tuning="{kpp: 0.4}")) == [
        ("loops.tic1.tuning.kpp", TUNING_LINE, 14, "not a parameter of law proportional (did "
         "you mean 'kp'?); parameters: kp, bias, bumpless_time")]


def test_a_value_the_law_refuses_is_placed_at_its_key(tmp_path):
    assert issues(config(tmp_path, tuning="{kp: 0.4, bias: fast}")) == [
        ("loops.tic1.tuning.bias", TUNING_LINE, 29, "must be a number (got 'fast')")]
    assert issues(config(tmp_path, tuning="{kp: -1}")) == [
        ("loops.tic1.tuning.kp", TUNING_LINE, 18, "must be a finite number > 0 (got -1)")]


def test_a_missing_required_key_is_named(tmp_path):
    assert issues(config(tmp_path, tuning="{bias: 0.1}")) == [
        ("loops.tic1.tuning", TUNING_LINE, 13, "missing parameter(s) 'kp' of law proportional "
         "(give them or use auto)")]


def test_auto_needs_a_tuning_rule(tmp_path):
    assert issues(config(tmp_path, tuning="auto")) == [
        ("loops.tic1.tuning", TUNING_LINE, 13, "law proportional has no tuning rule: give "
         "its parameters as numbers")]


def test_the_model_kinds_come_from_the_laws_declaration(tmp_path):
    assert issues(config(tmp_path, law="proportional_ifoptd")) == [
        ("loops.tic1.model.kind", 13, 19, "law proportional_ifoptd needs an IFOPTD model "
         "(kind: ifoptd); got 'foptd'")]


def test_the_tuning_rule_is_found_through_the_laws_entry(tmp_path):
    options = "    tuner_options: {speed: 0.5}\n"
    cfg = load_config(config(tmp_path, law="proportional_tuned", tuning="auto", extra=options))
    spec = cfg.loops["tic1"]
    assert spec.tuning == {"kp": 0.5} and spec.tuning_sources == {"kp": "kp = speed/|K|"}


@pytest.mark.parametrize("options, expected", [
    ("{sped: 2}", ("loops.tic1.tuner_options.sped", 21, 21, "not an option of the "
                   "proportional_tuned tuning rule (did you mean 'speed'?); options: speed")),
    ("{speed: -1}", ("loops.tic1.tuner_options.speed", 21, 28,
                     "must be a finite number > 0 (got -1.0)")),
])
def test_tuner_options_are_the_rules_own(tmp_path, options, expected):
    path = config(tmp_path, law="proportional_tuned", tuning="auto",
                  extra=f"    tuner_options: {options}\n")
    assert issues(path) == [expected]
