"""Replans in the rerun recording (mecflight/viz/tracks.py), read back from real .rrd files."""

from __future__ import annotations

import numpy as np
import pytest

from mecflight.viz import NullRecorder, make_recorder
from mecflight.viz.style import uav_color
from mecflight.viz.tracks import SUPERSEDED_COLOR
from tests.support.rrd import read_rrd

ATOL_M = 1e-3  # float32 positions


def rgba(color):
    r, g, b = color
    return (r << 24) | (g << 16) | (b << 8) | 0xFF


def test_log_replan_draws_the_new_and_the_superseded_paths_and_one_text_line(tmp_path):
    path = tmp_path / "replan.rrd"
    old = np.zeros((2, 10, 2))
    old[:, :, 0] = np.arange(10.0) * 20.0
    new = old.copy()
    new[0, 4:, 1] += 50.0  # only UAV 0 moves
    with make_recorder(f"save:{path}") as rec:
        rec.log_replan(8.0, 1, "periodic", old, new, 4, 100.0, rho_before=3.0, rho_after=2.5)
        rec.log_replan(20.0, 2, "uav_lost", new, new, 8, 100.0, rho_before=2.5, rho_after=2.4, changed=(1,))
        with pytest.raises(ValueError, match="n_uav, n_slot, 2"):
            rec.log_replan(22.0, 3, "periodic", old[:, :, :1], new, 4, 100.0)
    NullRecorder().log_replan(8.0, 1, "periodic", old, new, 4, 100.0)  # the no-op recorder has it too
    data = read_rrd(path)
    got = data["world/uav/0/replanned"]
    assert np.allclose(got.times["mission_time"], [8.0])
    strip = np.array(got.rows["mission_time"]["LineStrips3D:strips"][0][0])
    assert np.allclose(strip, np.hstack([new[0, 4:], np.full((6, 1), 100.0)]), atol=ATOL_M)
    assert got.rows["mission_time"]["LineStrips3D:colors"][0] == [rgba(uav_color(0))]
    grey = data["world/uav/0/superseded"]
    assert np.allclose(np.array(grey.rows["mission_time"]["LineStrips3D:strips"][0][0])[:, :2], old[0, 4:], atol=ATOL_M)
    assert grey.rows["mission_time"]["LineStrips3D:colors"][0] == [rgba(SUPERSEDED_COLOR)]
    assert np.allclose(data["world/uav/1/replanned"].times["mission_time"], [20.0])  # named in `changed`
    text = data["events/replans"].rows["mission_time"]["TextLog:text"]
    assert len(text) == 2 and "v1 (periodic) from slot 4" in text[0][0] and "3.0000 → 2.5000" in text[0][0]
    after = np.ravel(data["metrics/replan/rho_after"].rows["mission_time"]["Scalars:scalars"])
    assert np.allclose(after, [2.5, 2.4])
