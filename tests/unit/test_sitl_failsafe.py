"""The SITL's GCS-loss and battery failsafes (sitl.failsafe), on the pure functions with explicit times."""

from __future__ import annotations

import re
from dataclasses import replace
from types import SimpleNamespace

import pytest

from mecflight.cli import build_parser
from mecflight.cli.sitl import fleet_from_args
from sitl import failsafe
from sitl.config import Personality, VehicleConfig
from sitl.failsafe import Battery, FailsafeParams, announce, battery_level, check
from sitl.model import FlightParams, Mode, StepInputs, VehicleState, step
from sitl.params import default_values, defaults_from_wire, param_table
from sitl.vehicle import Vehicle

PX4 = StepInputs()
AP = StepInputs(ardupilot=True)


def flying(mode: Mode = Mode.OFFBOARD, **changes) -> VehicleState:
    return VehicleState(t_s=100.0, armed=True, landed=False, mode=mode, pos_ned_m=(10.0, 0.0, -50.0),
                        hold_ned_m=(10.0, 0.0, -50.0), mode_since_s=20.0, **changes)


def px4(**fs) -> StepInputs:
    return replace(PX4, failsafe=replace(FailsafeParams(), **fs))


def ardupilot(**fs) -> StepInputs:
    return replace(AP, failsafe=replace(FailsafeParams(), **fs))


def with_left(fraction: float, inputs: StepInputs = PX4, **changes) -> VehicleState:
    """Airborne with ``fraction`` of the pack's energy left."""
    return flying(energy_used_j=(1.0 - fraction) * inputs.params.battery_energy_j, **changes)


# ---------------------------------------------------------------- defaults and parameters


PX4_DEFAULTS = {"NAV_DLL_ACT": 0, "COM_DL_LOSS_T": 10, "BAT_LOW_THR": 0.15, "BAT_CRIT_THR": 0.07,
                "BAT_EMERGEN_THR": 0.05, "COM_LOW_BAT_ACT": 0, "COM_OF_LOSS_T": 1.0}
ARDUPILOT_DEFAULTS = {"FS_GCS_ENABLE": 0, "FS_GCS_TIMEOUT": 5.0, "BATT_LOW_VOLT": 10.5, "BATT_CRIT_VOLT": 0.0,
                      "BATT_LOW_MAH": 0.0, "BATT_CRIT_MAH": 0.0, "BATT_FS_LOW_ACT": 0, "BATT_FS_CRT_ACT": 0}


def test_defaults_are_what_px4_and_arducopter_ship():
    values = default_values(VehicleConfig(0))
    for name, value in {**PX4_DEFAULTS, **ARDUPILOT_DEFAULTS}.items():
        assert values[name] == pytest.approx(value), name
    assert FailsafeParams.from_values(values) == FailsafeParams()


def test_each_personality_lists_its_own_failsafe_parameters():
    px4_names = {s.name for s in param_table(Personality.PX4)}
    ap_names = {s.name for s in param_table(Personality.ARDUPILOT)}
    assert set(PX4_DEFAULTS) <= px4_names and not set(ARDUPILOT_DEFAULTS) & px4_names
    assert set(ARDUPILOT_DEFAULTS) <= ap_names and not (set(PX4_DEFAULTS) - {"COM_OF_LOSS_T"}) & ap_names


def test_param_set_changes_the_failsafe_inputs():
    v = Vehicle(VehicleConfig(0), now_s=lambda: 0.0)
    assert v.set_param("NAV_DLL_ACT", 3) and v.set_param("COM_DL_LOSS_T", 7) and v.set_param("COM_LOW_BAT_ACT", 3)
    assert (v.inputs.failsafe.dll_action, v.inputs.failsafe.dl_loss_s, v.inputs.failsafe.low_bat_action) == (3, 7, 3)
    assert not v.set_param("NAV_DLL_ACT", 2.5) and not v.set_param("COM_DL_LOSS_T", 4)  # PX4's minimum is 5 s
    assert not v.set_param("FS_GCS_ENABLE", 1)  # an ArduPilot name
    a = Vehicle(VehicleConfig(0, personality=Personality.ARDUPILOT), now_s=lambda: 0.0)
    assert a.set_param("FS_GCS_ENABLE", 5) and a.set_param("BATT_CRIT_MAH", 1500) and a.set_param("BATT_CAPACITY", 5000)
    assert (a.inputs.failsafe.gcs_enable, a.inputs.failsafe.crit_mah) == (5, 1500.0)
    assert a.inputs.params.battery_capacity_mah == 5000.0


def test_wire_defaults_are_checked_like_param_set():
    assert defaults_from_wire(Personality.PX4, {"COM_OBL_RC_ACT": 4.0}) == {"COM_OBL_RC_ACT": 4.0}
    assert defaults_from_wire(Personality.ARDUPILOT, {"RTL_ALT": 3000.0}) == {"RTL_RETURN_ALT": 30.0}
    for personality, wire, words in [(Personality.PX4, {"COM_OBL_RC_ACT": 8.0}, "outside [0, 7]"),
                                     (Personality.PX4, {"FS_GCS_ENABLE": 1.0}, "no such px4 parameter"),
                                     (Personality.PX4, {"MAV_SYS_ID": 3.0}, "read-only"),
                                     (Personality.PX4, {"NAV_DLL_ACT": 1.5}, "whole number")]:
        with pytest.raises(ValueError, match=re.escape(words)):
            defaults_from_wire(personality, wire)


def test_sitl_param_flag_boots_every_vehicle_with_the_value():
    args = build_parser().parse_args(["sitl", "--param", "COM_OBL_RC_ACT=4", "--param", "nav_dll_act=2"])
    fleet = fleet_from_args(args)
    assert len(fleet.vehicles) == 2
    for v in fleet.vehicles:
        assert v.get_param("COM_OBL_RC_ACT") == 4 and v.inputs.params.offboard_loss_action == 4
        assert v.inputs.failsafe.dll_action == 2
    with pytest.raises(ValueError, match=r"^--param COM_OBL_RC_ACT=9: outside"):
        fleet_from_args(build_parser().parse_args(["sitl", "--param", "COM_OBL_RC_ACT=9"]))


# ---------------------------------------------------------------- GCS (datalink) loss


@pytest.mark.parametrize("value, mode", [(1, Mode.HOLD), (2, Mode.RTL), (3, Mode.LAND)])
def test_px4_gcs_loss_acts_after_com_dl_loss_t_and_not_before(value, mode):
    inputs = px4(dll_action=value)
    s0 = flying()
    same, notes = check(s0, inputs, 10.0)  # exactly COM_DL_LOSS_T: not yet
    assert same == s0 and notes == []
    s, notes = check(s0, inputs, 10.01)
    assert s.mode is mode and s.datalink_lost and s.failsafe_count == 1 and s.failsafe_at_s == 100.0
    assert notes == [(failsafe.SEV_CRITICAL, f"Failsafe: GCS connection lost, {mode.value}")]
    assert failsafe.active(s)
    again, notes = check(replace(s, mode=Mode.OFFBOARD), inputs, 30.0)  # fires once per loss
    assert again.mode is Mode.OFFBOARD and notes == []
    back, notes = check(s, inputs, 0.5)
    assert not back.datalink_lost and notes == [(failsafe.SEV_INFO, "GCS connection regained")]


@pytest.mark.parametrize("value", [5, 6])
def test_px4_gcs_loss_terminate_and_disarm_stop_the_motors(value):
    s, notes = check(flying(), px4(dll_action=value), 11.0)
    assert not s.armed and "motors off" in notes[0][1]
    fell = step(s, PX4, 0.5)
    assert fell.vel_ned_m_s[2] > 4.0  # falling


def test_gcs_loss_is_off_by_default_never_counts_before_a_gcs_was_heard_and_not_on_the_ground():
    assert check(flying(), PX4, 1.0e6) == (flying(), [])
    assert check(flying(), px4(dll_action=2), None) == (flying(), [])
    parked = replace(flying(), landed=True)
    s, notes = check(parked, px4(dll_action=2), 11.0)
    assert s.mode is Mode.OFFBOARD and s.datalink_lost and len(notes) == 1


def test_px4_ignores_gcs_loss_while_landing():
    s, _ = check(flying(Mode.LAND), px4(dll_action=2), 11.0)
    assert s.mode is Mode.LAND and s.failsafe_count == 0


@pytest.mark.parametrize("value, mode", [(1, Mode.RTL), (3, Mode.RTL), (4, Mode.LAND), (5, Mode.LAND), (7, Mode.HOLD)])
def test_ardupilot_gcs_failsafe_after_fs_gcs_timeout(value, mode):
    inputs = ardupilot(gcs_enable=value)
    assert check(flying(), inputs, 5.0)[0].mode is Mode.OFFBOARD
    assert check(flying(), inputs, 5.01)[0].mode is mode


def test_ardupilot_fs_gcs_enable_2_continues_a_mission():
    inputs = ardupilot(gcs_enable=2)
    assert check(flying(Mode.MISSION), inputs, 6.0)[0].mode is Mode.MISSION
    assert check(flying(Mode.OFFBOARD), inputs, 6.0)[0].mode is Mode.RTL


def test_heartbeats_that_count_as_a_ground_station():
    v = SimpleNamespace(inputs=PX4, state=VehicleState(t_s=12.5), gcs_heard_s=None)
    hb = lambda type_, sysid: SimpleNamespace(type=type_, get_srcSystem=lambda: sysid)  # noqa: E731
    failsafe.heard(v, None, hb(18, 255))  # an onboard controller is not a GCS for PX4
    assert v.gcs_heard_s is None
    failsafe.heard(v, None, hb(failsafe.MAV_TYPE_GCS, 42))
    assert v.gcs_heard_s == 12.5
    a = SimpleNamespace(inputs=AP, state=VehicleState(t_s=3.0), gcs_heard_s=None)
    failsafe.heard(a, None, hb(failsafe.MAV_TYPE_GCS, 42))  # ArduPilot: only SYSID_MYGCS (255)
    assert a.gcs_heard_s is None
    failsafe.heard(a, None, hb(failsafe.MAV_TYPE_GCS, 255))
    assert a.gcs_heard_s == 3.0


# ---------------------------------------------------------------- battery


def test_px4_battery_levels_at_their_thresholds():
    assert [battery_level(with_left(f), PX4) for f in (0.1501, 0.1499, 0.0701, 0.0699, 0.0501, 0.0499)] == [
        Battery.OK, Battery.LOW, Battery.LOW, Battery.CRITICAL, Battery.CRITICAL, Battery.EMERGENCY]


def test_px4_default_battery_action_only_warns():
    s, notes = check(with_left(0.14), PX4, None)
    assert s.mode is Mode.OFFBOARD and s.battery_level == Battery.LOW and notes == [(4, "Battery low")]
    assert check(s, PX4, None) == (s, [])  # announced once
    s, notes = check(replace(s, energy_used_j=0.96 * PX4.params.battery_energy_j), PX4, None)
    assert s.mode is Mode.OFFBOARD and s.battery_level == Battery.EMERGENCY and notes == [(2, "Battery emergency")]


@pytest.mark.parametrize("value, at_critical, at_emergency", [(1, Mode.RTL, Mode.RTL), (2, Mode.LAND, Mode.LAND),
                                                               (3, Mode.RTL, Mode.LAND)])
def test_px4_com_low_bat_act(value, at_critical, at_emergency):
    inputs = px4(low_bat_action=value)
    assert check(with_left(0.0701), inputs, None)[0].mode is Mode.OFFBOARD  # low: warning only
    s, notes = check(with_left(0.0699), inputs, None)
    assert s.mode is at_critical and notes == [(2, f"Failsafe: battery critical, {at_critical.value}")]
    s, _ = check(replace(s, energy_used_j=0.951 * inputs.params.battery_energy_j), inputs, None)
    assert s.mode is at_emergency and s.battery_level == Battery.EMERGENCY


def test_a_battery_failsafe_does_not_turn_a_landing_into_a_return():
    s, notes = check(with_left(0.06, mode=Mode.LAND), px4(low_bat_action=1), None)
    assert s.mode is Mode.LAND and s.failsafe_count == 0 and "land" in notes[0][1]


def test_ardupilot_battery_by_voltage_and_by_remaining_capacity():
    # 6 cells: U = 6·(4.2 − 0.7·used); BATT_LOW_VOLT 22.0 V is crossed at used = 0.7619
    inputs = ardupilot(low_volt_v=22.0, low_action=2, crit_mah=2000.0, crit_action=1)
    energy = inputs.params.battery_energy_j
    s, notes = check(flying(energy_used_j=0.761 * energy), inputs, None)
    assert s.battery_level == Battery.OK and notes == []
    s, notes = check(flying(energy_used_j=0.763 * energy), inputs, None)
    assert s.mode is Mode.RTL and s.battery_level == Battery.LOW
    capacity_mah = inputs.params.battery_capacity_mah
    s, _ = check(replace(s, charge_used_c=(capacity_mah - 1999.0) * 3.6), inputs, None)
    assert s.mode is Mode.LAND and s.battery_level == Battery.CRITICAL
    assert battery_level(flying(energy_used_j=0.99 * energy), AP) == Battery.OK  # 10.5 V: a 3S pack's default


# ---------------------------------------------------------------- announcements


def test_announce_keeps_the_model_s_own_messages():
    before = flying()
    lost = replace(before, mode=Mode.HOLD, failsafe_count=1, failsafe_at_s=100.0)
    assert announce(before, lost, []) == [(4, "Failsafe: offboard signal lost, hold")]
    assert announce(before, replace(before, armed=False, landed=True), []) == [(6, "Disarmed by landing")]
    notes = [(2, "Failsafe: GCS connection lost, rtl")]
    assert announce(before, before, notes) == notes


def test_a_killed_ground_station_with_land_offboard_loss_lands_and_disarms_in_the_documented_time():
    """OFFBOARD at 100 m, the setpoint stream stops at t = 0: Land after COM_OF_LOSS_T, on the ground and
    disarmed within COM_OF_LOSS_T + (100 − MPC_LAND_ALT2)/MPC_Z_VEL_MAX_DN + MPC_LAND_ALT2/MPC_LAND_SPEED
    + COM_DISARM_LAND + 5 s (docs/sitl.md, Failsafes)."""
    from sitl.model import accept_setpoint, make_setpoint

    inputs = StepInputs(replace(FlightParams(), offboard_loss_action=4))
    sp, _ = make_setpoint(0.0, 0, (0.0, 0.0, -100.0), (8.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0)
    s = accept_setpoint(VehicleState(armed=True, landed=False, mode=Mode.OFFBOARD, pos_ned_m=(0.0, 0.0, -100.0),
                                     vel_ned_m_s=(8.0, 0.0, 0.0), setpoint_in_mode=True), sp)
    p = inputs.params
    bound = p.offboard_loss_s + (100 - p.land_alt2_m) / p.z_vel_dn_m_s + p.land_alt2_m / p.land_speed_m_s \
        + p.disarm_land_s + 5.0
    while s.armed and s.t_s < 200.0:
        s, _ = check(s, inputs, None)
        s = step(s, inputs, 0.02)
    assert not s.armed and s.landed and s.failsafe_count == 1
    assert s.t_s <= bound, (s.t_s, bound)
