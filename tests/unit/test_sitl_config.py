"""Vehicle configs (the planner's scenario reader), parameters, public API and CLI bad input of ``sitl``."""

from __future__ import annotations

import argparse

import numpy as np
import pymap3d
import pytest

import sitl
from planner.scenario import Scenario, load_scenario
from sitl import Personality, VehicleConfig, default_configs
from sitl.params import default_values, param_table

from mecflight.cli import main
from mecflight.cli.sitl import fleet_from_args
from mecflight.vehicles import vehicle_configs

EXPECTED_ALL = {
    "Fleet", "FleetStats", "Vehicle", "VehicleConfig", "Personality", "Propulsion", "default_configs",
    "ports_of", "VehicleState", "Setpoint", "FlightParams", "StepInputs", "Mode", "Result",
    "Outcome", "step", "DropCounters", "ScaledClock", "ManualClock",
}


def test_public_api_is_held():
    assert set(sitl.__all__) == EXPECTED_ALL
    for name in sitl.__all__:
        assert hasattr(sitl, name)


def test_sitl_imports_neither_planner_nor_mecflight():
    import pathlib

    for path in pathlib.Path(sitl.__file__).parent.glob("*.py"):
        text = path.read_text()
        assert "import planner" not in text and "from planner" not in text, path
        assert "import mecflight" not in text and "from mecflight" not in text, path


def test_default_configs_are_distinct_vehicles():
    configs = default_configs(3, "ardupilot")
    assert [c.instance for c in configs] == [0, 1, 2] and [c.sysid for c in configs] == [1, 2, 3]
    assert all(c.personality is Personality.ARDUPILOT for c in configs)
    east, north, _ = pymap3d.geodetic2enu(configs[2].home_lat_deg, configs[2].home_lon_deg, configs[2].home_alt_m,
                                          *sitl.config.DEFAULT_ORIGIN)
    assert float(east) == pytest.approx(100.0, abs=1e-6) and float(north) == pytest.approx(0.0, abs=1e-6)
    with pytest.raises(ValueError, match="count"):
        default_configs(0)


def _homes_in_area_m(configs: list[VehicleConfig], scenario: Scenario) -> np.ndarray:
    o = scenario.origin
    enu = [pymap3d.geodetic2enu(c.home_lat_deg, c.home_lon_deg, c.home_alt_m, o.lat_deg, o.lon_deg, o.alt_m)
           for c in configs]
    return np.array([[float(e), float(n)] for e, n, _u in enu])


def test_vehicle_configs_take_the_scenarios_keys(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text("[origin]\nlat_deg = 10.0\nlon_deg = 20.0\nalt_m = 5.0\n"
                    "[uav]\naccel_max_m_s2 = 3.0\n[propulsion]\ninduced_power_w = 100.0\n")
    scenario = load_scenario(path)
    configs = vehicle_configs(scenario, "ardupilot")
    assert len(configs) == 2 and all(c.personality is Personality.ARDUPILOT for c in configs)
    assert configs[0].accel_max_m_s2 == 3.0 and configs[0].speed_max_m_s == 60.0
    assert configs[0].propulsion.induced_power_w == 100.0
    assert configs[0].propulsion.blade_profile_power_w == 79.86
    np.testing.assert_allclose(_homes_in_area_m(configs, scenario), scenario.uav.start_pos_m, atol=1e-6)


def _sitl_args(argv: list[str]) -> argparse.Namespace:
    from mecflight.cli import build_parser

    return build_parser().parse_args(["sitl", *argv])


@pytest.mark.parametrize("count", [1, 2, 3, 4, 6])
def test_sitl_homes_are_the_plans_start_points(tmp_path, count):
    """Issue: with 4 UAVs and no start_pos_m the SITL put homes 50 m apart; now they are the plan's."""
    from mecflight.planning import plan as plan_mission

    path = tmp_path / "s.toml"
    path.write_text(f"[uav]\ncount = {count}\n")
    plan = plan_mission(str(path), "local", 0)
    fleet = fleet_from_args(_sitl_args(["--scenario", str(path)]))
    homes = _homes_in_area_m([v.config for v in fleet.vehicles], plan.scenario)
    np.testing.assert_allclose(homes, plan.decisions.pos_m[:, 0, :], atol=1e-6)
    # --count M on the default scenario gives the homes of a scenario with uav.count = M
    fleet = fleet_from_args(_sitl_args(["--count", str(count)]))
    np.testing.assert_allclose(_homes_in_area_m([v.config for v in fleet.vehicles], plan.scenario), homes, atol=1e-6)
    # --instance I is vehicle I of that fleet
    last = fleet_from_args(_sitl_args(["--scenario", str(path), "--instance", str(count - 1)]))
    assert [v.config.instance for v in last.vehicles] == [count - 1]
    np.testing.assert_allclose(_homes_in_area_m([last.vehicles[0].config], plan.scenario), homes[-1:], atol=1e-6)


def test_param_defaults_derive_limits_and_accept_overrides():
    cfg = VehicleConfig(instance=0, speed_max_m_s=50.0, param_defaults={"MIS_TAKEOFF_ALT": 12.0})
    values = default_values(cfg)
    assert values["MPC_XY_VEL_MAX"] == pytest.approx(50.0 * cfg.control_headroom)
    assert values["MIS_TAKEOFF_ALT"] == 12.0 and values["MAV_SYS_ID"] == 1.0
    with pytest.raises(ValueError, match="unknown parameter"):
        default_values(VehicleConfig(instance=0, param_defaults={"NOPE": 1.0}))
    with pytest.raises(ValueError, match="outside"):
        default_values(VehicleConfig(instance=0, param_defaults={"COM_OF_LOSS_T": -3.0}))


def test_param_tables_have_required_names():
    px4 = {p.name for p in param_table(Personality.PX4)}
    assert {"MIS_TAKEOFF_ALT", "RTL_RETURN_ALT", "COM_OF_LOSS_T", "COM_OBL_RC_ACT", "MPC_XY_VEL_MAX"} <= px4
    ap = {p.name for p in param_table(Personality.ARDUPILOT)}
    assert {"RTL_ALT", "WPNAV_SPEED", "GUID_TIMEOUT"} <= ap
    assert all(len(p.name) <= 16 for p in param_table(Personality.ARDUPILOT))


def test_vehicle_config_validates():
    with pytest.raises(ValueError):
        VehicleConfig(instance=-1)
    with pytest.raises(ValueError):
        VehicleConfig(instance=0, home_lat_deg=95.0)
    with pytest.raises(ValueError):
        VehicleConfig(instance=0, personality="inav")


@pytest.mark.parametrize(
    "argv,fragment",
    [
        (["--count", "0"], "--count"),
        (["--count", "2", "--instance", "1"], "not allowed"),
        (["--speedup", "0"], "--speedup"),
        (["--speedup", "nan"], "--speedup"),
        (["--personality", "inav"], "--personality"),
        (["--bind", "localhost"], "bind address"),
        (["--scenario", "/no/such/file.toml"], "/no/such/file.toml: no such file"),
        (["--port-offset", "60000"], "--port-offset"),
        (["--physics-hz", "10"], "--physics-hz: 10: must be a number of Hz in [50, 2000]"),
        (["--bogus"], "unrecognized"),
    ],
)
def test_cli_bad_input_is_one_line_and_exit_2(capsys, argv, fragment):
    with pytest.raises(SystemExit) as info:
        raise SystemExit(main(["sitl", *argv]))
    assert info.value.code == 2
    err = capsys.readouterr().err
    lines = err.splitlines()
    assert len(lines) == 1 and fragment in lines[0], lines
    assert "Traceback" not in err


@pytest.mark.parametrize("text", ["[uav]\ncount = 0\n", "[uav]\nstart_pos_m = [[1.0]]\n", "not toml [",
                                  "[users]\nunrelated = 1\n", "[uav]\nspeed_max_m_s = -1.0\n"])
def test_bad_scenario_gets_the_same_line_from_sitl_as_from_plan(tmp_path, capsys, text):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    assert main(["plan", str(path), "-o", str(tmp_path / "p.json")]) == 2
    from_plan = capsys.readouterr().err
    assert main(["sitl", "--scenario", str(path)]) == 2
    from_sitl = capsys.readouterr().err
    assert from_sitl == from_plan and len(from_plan.splitlines()) == 1 and str(path) in from_plan


def test_cli_bad_signing_key_file(tmp_path, capsys):
    key = tmp_path / "key"
    key.write_text("ab" * 31)
    assert main(["sitl", "--signing-key-file", str(key)]) == 2
    assert capsys.readouterr().err == f"{key}: signing key: expected 64 hex characters (32 bytes), got 62\n"
    assert main(["sitl", "--signing-key-file", str(tmp_path / "missing")]) == 2
    assert capsys.readouterr().err == f"{tmp_path / 'missing'}: signing key: no such file\n"
    key.write_text("00" * 32)  # the same reader as `fly --signing-key-file`: an all-zero key is refused here too
    assert main(["sitl", "--signing-key-file", str(key)]) == 2
    assert "all zeros" in capsys.readouterr().err


def test_python_m_sitl_points_at_mecflight_sitl():
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-m", "sitl", "--count", "2"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "mecflight sitl" in proc.stderr and "Traceback" not in proc.stderr
