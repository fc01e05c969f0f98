"""The same sweep, bit for bit, in one process, on a local pool and on a Dask cluster of two
worker processes started here on 127.0.0.1 (loopback only)."""

import json
from pathlib import Path

import pytest

from runtime.cli.main import main
from runtime.config import load_config
from runtime.robustness.executors import ExecutorError, run_cells, run_dask
from runtime.robustness.study import build_study

CASE41 = Path(__file__).resolve().parents[2] / "config" / "examples" / "paper-4.1-imsmc.yaml"
ARGS = [str(CASE41), "--loop", "tic1", "--laws", "imsmc,imc", "--gain-error", "0.8,1,1.25",
        "--dead-time-error", "1:1.4:3", "--tau-error", "1", "--duration", "150", "--json"]


@pytest.fixture(scope="module")
def study():
    return build_study(load_config(CASE41), "tic1", laws=["imsmc", "imc"],
                       gain=(0.8, 1.0, 1.25), dead_time=(1.0, 1.2, 1.4), duration=150.0,
                       noise_sd=0.002, seed=7)


@pytest.fixture(scope="module")
def serial(study):
    return run_cells(study.specs, workers=1)


def test_pool_equals_one_process(study, serial):
    assert len(serial) == 18 and [c["index"] for c in serial] == list(range(18))
    assert json.dumps(run_cells(study.specs, workers=2)) == json.dumps(serial)


@pytest.fixture(scope="module")
def cluster():
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None,
                                  protocol="tcp") as c:
        assert c.scheduler_address.startswith("tcp://127.0.0.1:")
        yield c.scheduler_address


def test_dask_equals_one_process(study, serial, cluster):
    seen = []
    cells = run_dask(study.specs, cluster, progress=lambda d, n: seen.append((d, n)))
    assert json.dumps(cells) == json.dumps(serial)
    assert seen[-1] == (18, 18)


def test_cli_json_is_the_same_bits_on_one_worker_and_on_dask(cluster, capsys):
    assert main(["robustness", *ARGS, "--workers", "1"]) == 0
    local = capsys.readouterr().out
    assert main(["robustness", *ARGS, "--dask", cluster]) == 0
    remote = capsys.readouterr()
    assert remote.out == local
    assert "robustness: 18/18 cells" in remote.err
    doc = json.loads(local)
    assert [c["index"] for c in doc["cells"]] == list(range(18))
    assert set(doc["ranking"]["nominal"]) == {"imsmc", "imc"}


def test_unreachable_scheduler_is_a_clear_error(study):
    pytest.importorskip("distributed")
    with pytest.raises(ExecutorError, match="cannot reach the Dask scheduler at tcp://127.0.0.1:9"):
        run_dask(study.specs[:1], "tcp://127.0.0.1:9", timeout=2.0)
