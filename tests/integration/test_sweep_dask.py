"""Sweeps on a Dask distributed cluster give the same CSV as a serial run."""

import csv

import pytest

from mecflight import sweeps as experiments
from mecflight.cli import main
from planner.scenario import Scenario

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]

TINY = Scenario().replace(time={"horizon_s": 48.0, "n_slots": 16}, users={"count": 4}, uav={"tasks_per_slot_max": 2})


def _metric_rows(path):
    with open(path, newline="") as fh:
        return [{k: v for k, v in r.items() if k != "runtime_s"} for r in csv.DictReader(fh)]


@pytest.fixture(scope="module")
def cluster():
    distributed = pytest.importorskip("distributed")
    # Real worker processes on loopback: cells cross a process boundary as they would on a user's cluster.
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address="127.0.0.1:0", death_timeout=60) as local:
        yield local


def test_dask_sweep_equals_serial(tmp_path, cluster):
    serial = experiments.sweep("users", TINY, "2,4", seeds=2, out=tmp_path / "serial", workers=1, figure=False)
    dask = experiments.sweep("users", TINY, "2,4", seeds=2, out=tmp_path / "dask", cluster=cluster.scheduler_address,
                             figure=False)
    assert dask.computed == serial.computed == 2 * 2 * 8
    assert _metric_rows(tmp_path / "serial" / "users.csv") == _metric_rows(tmp_path / "dask" / "users.csv")


def test_cli_compare_on_the_cluster(tmp_path, cluster, capsys):
    scenario = tmp_path / "tiny.toml"
    scenario.write_text(TINY.to_toml())
    assert main(["compare", str(scenario), "--seeds", "2", "--cluster", cluster.scheduler_address,
                 "--out", str(tmp_path / "dask")]) == 0
    assert main(["compare", str(scenario), "--seeds", "2", "--workers", "1", "--out", str(tmp_path / "serial")]) == 0
    assert _metric_rows(tmp_path / "dask" / "compare.csv") == _metric_rows(tmp_path / "serial" / "compare.csv")
    assert "16 cells run" in capsys.readouterr().out


def test_unreachable_scheduler_is_one_line_exit_2(tmp_path, capsys):
    assert main(["compare", "--seeds", "1", "--methods", "local", "--cluster", "tcp://127.0.0.1:9", "--connect-timeout", "2",
                 "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("--cluster: tcp://127.0.0.1:9: cannot reach a Dask scheduler")
