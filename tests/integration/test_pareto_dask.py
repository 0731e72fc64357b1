"""`mecflight pareto --cluster`: the points on a Dask cluster give the same front as a serial run."""

import pytest

from mecflight.cli import main
from mecflight.fronts import pareto
from planner.scenario import Scenario

pytestmark = [pytest.mark.integration, pytest.mark.timeout(240)]

# 16 slots of 3 s: both phases (scan, epsilon) still have points to farm out.
SMALL = Scenario.default().replace(users={"count": 4, "deadline_min_s": 0.5, "deadline_max_s": 20.0},
                                   time={"horizon_s": 48.0, "n_slots": 16})
_KEY = ("point", "kind", "w_miss", "delay_s", "uav_energy_j", "offloaded_bits", "deadline_misses", "objective")


def test_dask_front_equals_serial(tmp_path):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address="127.0.0.1:0", death_timeout=60) as cluster:
        dask = pareto(SMALL, 5, tmp_path / "dask", objectives="delay,bits,misses", cluster=cluster.scheduler_address,
                      figure=False)
    serial = pareto(SMALL, 5, tmp_path / "serial", objectives="delay,bits,misses", workers=1, figure=False)
    assert [tuple(r[k] for k in _KEY) for r in dask.points] == [tuple(r[k] for k in _KEY) for r in serial.points]
    assert any(r["kind"] == "epsilon" for r in dask.points)  # both phases ran on the cluster


def test_unreachable_scheduler_is_one_line_exit_2(tmp_path, capsys):
    assert main(["pareto", "--points", "2", "--cluster", "tcp://127.0.0.1:9", "--connect-timeout", "2",
                 "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("--cluster: tcp://127.0.0.1:9: cannot reach a Dask scheduler")
