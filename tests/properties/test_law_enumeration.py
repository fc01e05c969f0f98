"""The properties enumerate the law registry: a registered law without a tuning rule is left
out of the block properties (it has no tuning to start from), and their collection does not
break on it."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from runtime.laws import LAWS
from tests.config.plugin_law import Proportional, register
from tests.properties.test_block_inputs import law_specs

REPO = Path(__file__).resolve().parents[2]


def test_a_law_without_a_tuning_rule_is_left_out(monkeypatch):
    register(monkeypatch, Proportional)
    kinds = {name[:-1] for name in law_specs()}        # "imsmc+", "imsmc-", ...
    assert kinds == set(LAWS) - {"proportional"}


def test_collection_does_not_break_on_a_law_without_a_tuning_rule():
    code = ("import sys, pytest; from runtime.laws import LAWS; "
            "LAWS['proportional'] = 'tests.config.plugin_law:Proportional'; "
            "sys.exit(pytest.main(['--collect-only', '-q', '-p', 'no:cacheprovider', "
            "'tests/properties/test_block_inputs.py']))")
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "1 test collected" in r.stdout and "error" not in r.stdout.lower()
