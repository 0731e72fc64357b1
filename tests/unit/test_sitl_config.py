"""Scenario reading, configs, parameters, public API and CLI bad input of ``sitl``."""

from __future__ import annotations

import io

import pymap3d
import pytest

import sitl
from sitl import Personality, ScenarioError, VehicleConfig, configs_from_scenario
from sitl.cli import main
from sitl.params import default_values, param_table

EXPECTED_ALL = {
    "Fleet", "FleetStats", "Vehicle", "VehicleConfig", "Personality", "Propulsion", "configs_from_scenario",
    "ScenarioError", "ports_of", "VehicleState", "Setpoint", "FlightParams", "StepInputs", "Mode", "Result",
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


def test_defaults_without_scenario():
    configs = configs_from_scenario(None)
    assert [c.instance for c in configs] == [0, 1]
    assert [c.sysid for c in configs] == [1, 2]
    lat, lon, alt = pymap3d.enu2geodetic(800.0, 1200.0, 0.0, 47.397742, 8.545594, 488.0)
    assert configs[0].home_lat_deg == pytest.approx(float(lat))
    assert configs[0].home_lon_deg == pytest.approx(float(lon))
    assert configs[0].home_alt_m == pytest.approx(float(alt))
    assert configs[0].speed_max_m_s == 60.0 and configs[0].jerk_max_m_s3 == 20.0


def test_scenario_keys_and_extra_instances(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(
        "[origin]\nlat_deg = 10.0\nlon_deg = 20.0\nalt_m = 5.0\n"
        "[uav]\ncount = 2\nstart_pos_m = [[0.0, 0.0]]\naccel_max_m_s2 = 3.0\n"
        "[propulsion]\ninduced_power_w = 100.0\n"
        "[users]\nunrelated = 1\n"
    )
    configs = configs_from_scenario(path, count=3, personality="ardupilot")
    assert len(configs) == 3
    assert configs[0].home_lat_deg == pytest.approx(10.0)
    assert configs[0].accel_max_m_s2 == 3.0 and configs[0].speed_max_m_s == 60.0
    assert configs[0].propulsion.induced_power_w == 100.0
    assert configs[0].propulsion.blade_profile_power_w == 79.86
    assert all(c.personality is Personality.ARDUPILOT for c in configs)
    e1, n1, _ = pymap3d.geodetic2enu(configs[1].home_lat_deg, configs[1].home_lon_deg, configs[1].home_alt_m,
                                     10.0, 20.0, 5.0)
    e2, _n2, _ = pymap3d.geodetic2enu(configs[2].home_lat_deg, configs[2].home_lon_deg, configs[2].home_alt_m,
                                      10.0, 20.0, 5.0)
    assert float(e1) == pytest.approx(50.0, abs=1e-6) and float(n1) == pytest.approx(0.0, abs=1e-6)
    assert float(e2) == pytest.approx(100.0, abs=1e-6)


@pytest.mark.parametrize(
    "text,fragment",
    [
        ("[origin]\nlat_deg = 'north'\n", "origin.lat_deg"),
        ("[uav]\ncount = 0\n", "uav.count"),
        ("[uav]\nstart_pos_m = [[1.0]]\n", "start_pos_m[0]"),
        ("[uav]\nspeed_max_m_s = -1.0\n", "speed_max_m_s"),
        ("not toml [", "invalid TOML"),
        ("uav = 3\n", "[uav] must be a table"),
    ],
)
def test_bad_scenarios_raise_one_line(tmp_path, text, fragment):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError) as info:
        configs_from_scenario(path)
    assert fragment in str(info.value) and "\n" not in str(info.value)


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
        (["--scenario", "/no/such/file.toml"], "no such file"),
        (["--port-offset", "60000"], "--port-offset"),
        (["--physics-hz", "10"], "physics_hz"),
        (["--bogus"], "unrecognized"),
    ],
)
def test_cli_bad_input_is_one_line_and_exit_2(argv, fragment):
    out, err = io.StringIO(), io.StringIO()
    assert main(argv, stdout=out, stderr=err) == 2
    lines = err.getvalue().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sitl: ") and fragment in lines[0], lines
    assert "Traceback" not in err.getvalue()


def test_cli_bad_signing_key_file(tmp_path):
    key = tmp_path / "key"
    key.write_text("ab" * 31)
    err = io.StringIO()
    assert main(["--signing-key-file", str(key)], stdout=io.StringIO(), stderr=err) == 2
    assert "64 hex characters" in err.getvalue()
    err = io.StringIO()
    assert main(["--signing-key-file", str(tmp_path / "missing")], stdout=io.StringIO(), stderr=err) == 2
    assert err.getvalue().startswith("sitl: signing key file")


def test_cli_help_exits_zero(capsys):
    assert main(["--help"]) == 0
    assert "--signing-key-file" in capsys.readouterr().out
