"""`smcrt robustness`: option errors are precise, outputs are written."""

import json
from pathlib import Path

import pytest

from runtime.cli.main import main

EXAMPLES = Path(__file__).resolve().parents[2] / "config" / "examples"
CASE41 = str(EXAMPLES / "paper-4.1-imsmc.yaml")


@pytest.mark.parametrize("args, message", [
    (["--gain-error", "0.8,,1"], "--gain-error: '' in '0.8,,1' is not a number"),
    (["--tau-error", "1:2"], "--tau-error: range '1:2' must be lo:hi:n (3 parts, got 2)"),
    (["--dead-time-error", "0.5:2:1"], "--dead-time-error: n in '0.5:2:1' must be between 2"),
    (["--dead-time-error=-1,1"], "--dead-time-error: factor '-1' in '-1,1' must be a finite"),
    (["--laws", "imsmc,,imc"], "--laws: an empty name in 'imsmc,,imc'"),
    (["--laws", "imsmc,pidd"], "unknown law kind 'pidd'"),
    (["--laws", "imsmc,imsmc"], "--laws: imsmc is given twice"),
    (["--loop", "tic2"], "no loop named 'tic2'; loops: tic1"),
])
def test_bad_options_exit_2_with_the_reason(args, message, capsys):
    argv = ["robustness", CASE41, "--loop", "tic1", "--workers", "1"] + args
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err, err


@pytest.mark.parametrize("args, message", [
    (["--workers", "0"], "argument --workers: must be >= 1, got '0'"),
    (["--noise", "-0.1"], "argument --noise: must be a finite number >= 0, got '-0.1'"),
    (["--bound", "0.5"], "argument --bound: must be >= 1"),
    (["--workers", "2", "--dask", "tcp://127.0.0.1:1"], "not allowed with argument"),
])
def test_bad_option_values_are_usage_errors(args, message, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["robustness", CASE41, "--loop", "tic1"] + args)
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


def test_table_json_and_maps(tmp_path, capsys):
    out = tmp_path / "maps"
    argv = ["robustness", CASE41, "--loop", "tic1", "--laws", "imc,smc", "--gain-error",
            "1,1.25", "--tau-error", "1", "--dead-time-error", "1,1.3", "--duration", "150",
            "--workers", "1", "--out", str(out)]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "ranking, nominal: imc, smc" in text
    assert text.splitlines()[2].split()[:2] == ["law", "IAE"]
    doc = json.loads((out / "robustness.json").read_text())
    assert len(doc["cells"]) == 8
    assert doc["scenario"]["source"].endswith("paper-4.1-imsmc.scenario.yaml")
    assert doc["scenario"]["duration"] == 150.0
    assert doc["criterion"]["envelope_tolerance"] == 0.05
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert "map-imc-verdict.png" in pngs and "map-smc-iae_sp.png" in pngs
    assert len(pngs) == 2 * 7
    # --scenario default: the generated scenario although the config names one
    assert main(argv[:-2] + ["--scenario", "default", "--json"]) == 0
    gen = json.loads(capsys.readouterr().out)["scenario"]
    assert gen["source"] == "default" and gen["sp"] == 1.0 and gen["duration"] == 150.0
    assert all((out / p).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs)
