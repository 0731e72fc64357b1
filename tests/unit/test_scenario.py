"""Scenario TOML round trip, defaults, and one-line errors for bad input."""

import pytest

from planner.errors import InputError
from planner.instance import generate_instance
from planner.scenario import Scenario, load_scenario, scenario_from_dict


def test_default_round_trips_through_toml(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(Scenario().to_toml())
    assert load_scenario(path) == Scenario()


def test_paper_defaults():
    s = Scenario()
    assert (s.area.size_x_m, s.area.size_y_m) == (2500.0, 3000.0)
    assert (s.time.horizon_s, s.time.n_slots, s.time.slot_s) == (100.0, 50, 2.0)
    assert s.uav.start_pos_m == ((800.0, 1200.0), (2000.0, 1000.0))
    assert (s.uav.speed_min_m_s, s.uav.speed_max_m_s, s.uav.cpu_max_hz) == (20.0, 60.0, 1.2e9)
    assert (s.users.count, s.users.cpu_hz) == (8, 340e6)


def test_more_uavs_get_spread_start_positions_inside_the_area():
    s = Scenario().replace(uav={"count": 6})
    assert len(s.uav.start_pos_m) == 6
    assert all(0 <= x <= 2500 and 0 <= y <= 3000 for x, y in s.uav.start_pos_m)


@pytest.mark.parametrize(
    "text, key, fragment",
    [
        ("[uav]\naltitude_m = 0\n", "uav.altitude_m", "must be > 0"),
        ("[uav]\nspeed_min_m_s = 70\n", "uav.speed_min_m_s", "exceeds"),
        ("[time]\nn_slots = 1\n", "time.n_slots", ">= 2"),
        ("[uav]\nstart_pos_m = [[-5, 10], [2000, 1000]]\n", "uav.start_pos_m[0]", "outside the area"),
        ("[users]\ntask_bits_min = -1\n", "users.task_bits_min", "must be > 0"),
        ("[uav]\nwings = 2\n", "uav.wings", "unknown key"),
        ("[boat]\nx = 1\n", "boat", "unknown section"),
        ("[uav]\ncount = 'two'\n", "uav.count", "expected an integer"),
        ("[uav]\naltitude_m = true\n", "uav.altitude_m", "expected a number"),
        ("[uav]\ncount = 3\nstart_pos_m = [[1, 1], [2000, 1000]]\n", "uav.start_pos_m", "uav.count is 3"),
        ("[uav]\nstart_pos_m = [[800, 1200], [801, 1200]]\n", "uav.start_pos_m[1]", "separation"),
        ("[solver]\nbackend = 'cplex'\n", "solver.backend", "one of"),
    ],
)
def test_bad_values_name_file_and_key(tmp_path, text, key, fragment):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(InputError) as info:
        load_scenario(path)
    message = str(info.value)
    assert message.startswith(f"{path}: {key}: ")
    assert fragment in message
    assert "\n" not in message


def test_missing_and_invalid_files(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        load_scenario(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("x = [")
    with pytest.raises(InputError, match="invalid TOML"):
        load_scenario(bad)


def test_instance_is_reproducible_by_seed():
    s = Scenario()
    a, b, c = generate_instance(s, 7), generate_instance(s, 7), generate_instance(s, 8)
    assert a == b
    assert a != c
    assert a.task_bits.shape == (50, 8) and a.user_pos_m.shape == (8, 2)
    assert ((a.task_bits >= 4e6) & (a.task_bits <= 12e6)).all()
    assert ((a.deadline_s >= 0.1) & (a.deadline_s <= 75)).all()


def test_partial_scenario_takes_defaults():
    s = scenario_from_dict({"users": {"count": 3}})
    assert s.users.count == 3 and s.uav == Scenario().uav
