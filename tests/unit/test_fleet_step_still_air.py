"""In still air the fleet step (sitl.fleetstep) is the single vehicle's ideal point mass to the bit, in every mode.

Still-air vehicles used to step alone (``Vehicle.advance``) to keep today's flights bit-identical; they now
step in the fleet's numpy pass, so this holds each mode's reference, the point mass's speed limits, the
touch-down, auto-disarm, and the failsafes the fleet only runs where its gate says they may act (battery,
GCS loss, offboard loss) against ``Vehicle.advance`` with ``==`` on the whole state and the STATUSTEXTs.
"""

from __future__ import annotations

import math
from dataclasses import replace

from sitl import model
from sitl.config import Personality, VehicleConfig
from sitl.fleetstep import FleetStep
from sitl.model import Mode, RtlPhase, Setpoint
from sitl.vehicle import Vehicle

DT = 0.02


def _circle(t_s: float) -> Setpoint:
    w = 25.0 / 120.0
    c, s = math.cos(w * t_s), math.sin(w * t_s)
    return Setpoint(t_s, (120.0 * c - 120.0, 120.0 * s, -25.0), (-25.0 * s, 25.0 * c, 0.0),
                    (-25.0 * w * c, -25.0 * w * s, 0.0), yaw_rad=w * t_s)


def _velocity(t_s: float) -> Setpoint:  # velocity only, yaw rate: the position is free
    return Setpoint(t_s, (None, None, -20.0), (8.0 * math.cos(0.3 * t_s), 6.0, None), yaw_rate_rad_s=0.4)


def _accel(t_s: float) -> Setpoint:  # acceleration only on two axes: open loop there
    return Setpoint(t_s, (None, None, -20.0), (None, None, None), (1.5 * math.sin(0.5 * t_s), -0.8, None))


def _fast(t_s: float) -> Setpoint:  # beyond MPC_XY_VEL_MAX: the point mass's speed clip
    return Setpoint(t_s, (70.0 * t_s, 0.0, -30.0), (70.0, 0.0, 0.0), (0.0, 0.0, 0.0))


# (what it does, config overrides, state overrides, setpoint stream or None, stream stops after s)
KINDS = [
    ("circle", {}, dict(mode=Mode.OFFBOARD), _circle, None),
    ("velocity", {}, dict(mode=Mode.OFFBOARD), _velocity, None),
    ("acceleration", {}, dict(mode=Mode.OFFBOARD), _accel, None),
    ("too fast", {"MPC_XY_VEL_MAX": 20.0}, dict(mode=Mode.OFFBOARD), _fast, None),
    ("offboard loss → RTL", {"COM_OF_LOSS_T": 0.5, "COM_OBL_RC_ACT": 3}, dict(mode=Mode.OFFBOARD), _circle, 2.0),
    ("hold far", {}, dict(mode=Mode.HOLD, hold_ned_m=(80.0, -40.0, -35.0)), None, None),
    ("take-off", {}, dict(landed=True, pos_ned_m=(0.0, 0.0, 0.0)), None, None),
    ("land, disarm", {}, dict(mode=Mode.LAND, pos_ned_m=(3.0, 1.0, -2.0)), None, None),
    ("rtl", {"RTL_RETURN_ALT": 30.0}, dict(mode=Mode.RTL, pos_ned_m=(60.0, 20.0, -12.0), rtl_phase=RtlPhase.CLIMB,
                                           rtl_alt_m=30.0, rtl_target_ne_m=(0.0, 0.0)), None, None),
    ("battery critical → land", {"COM_LOW_BAT_ACT": 2}, dict(mode=Mode.OFFBOARD), _circle, None),
    ("GCS loss → RTL", {"NAV_DLL_ACT": 2, "COM_DL_LOSS_T": 5}, dict(mode=Mode.OFFBOARD), _circle, None),
    ("ardupilot guided", {}, dict(mode=Mode.OFFBOARD), _circle, None),
    ("ardupilot battery → RTL", {"BATT_FS_LOW_ACT": 2, "BATT_LOW_VOLT": 23.5}, dict(mode=Mode.OFFBOARD), _circle, None),
]


def _vehicles() -> list[Vehicle]:
    out = []
    for i, (name, params, state, _sp, _stop) in enumerate(KINDS):
        ardupilot = name.startswith("ardupilot")
        c = VehicleConfig(instance=i, personality=Personality.ARDUPILOT if ardupilot else Personality.PX4,
                          param_defaults={"COM_OF_LOSS_T": 5.0, **params} if not ardupilot else params)
        v = Vehicle(c, lambda: 0.0)
        hold = state.get("pos_ned_m", (0.0, 0.0, -20.0))
        v.state = replace(v.state, **{"armed": True, "landed": False, "pos_ned_m": hold, "hold_ned_m": hold, **state})
        if name.startswith("take-off"):
            v.state, _ = model.takeoff(v.state, v.inputs, 6.0)
        if "battery" in name:  # PX4: past low (a warning), just short of critical (it trips in flight)
            p, used = v.inputs.params, 0.926 if not ardupilot else 0.84
            v.state = replace(v.state, energy_used_j=used * p.battery_energy_j,
                              charge_used_c=used * p.battery_capacity_mah * 3.6)
        if "GCS" in name:
            v.gcs_heard_s = 0.0  # heard once at the start, never again
        if ardupilot:
            v.state = replace(v.state, setpoint_in_mode=True)
        v.said = []
        v.statustext = lambda severity, text, said=v.said: said.append((severity, text))
        out.append(v)
    return out


def _fly(vehicles: list[Vehicle], seconds: float, stepper) -> None:
    for k in range(int(round(seconds / DT))):
        for v, (_name, _p, _s, stream, stop) in zip(vehicles, KINDS):
            if stream is not None and k % 3 == 0 and (stop is None or v.state.t_s < stop):
                v.state = model.accept_setpoint(v.state, stream(v.state.t_s))
        stepper()


def test_still_air_fleet_step_is_the_single_step_to_the_bit():
    alone, fleet = _vehicles(), _vehicles()
    stepper = FleetStep(list(reversed(fleet)), pass_min=1)  # in the numpy pass, however few
    assert not stepper.alone
    _fly(alone, 20.0, lambda: [v.advance(DT) for v in alone])
    _fly(fleet, 20.0, lambda: stepper.advance(DT))
    for (name, *_rest), a, f in zip(KINDS, alone, fleet):
        assert f.state == a.state, name
        assert f.seen == a.seen and f.said == a.said, name
    by = {name: v for (name, *_r), v in zip(KINDS, fleet)}
    # the cases did what they are there for
    assert abs(by["too fast"].state.horizontal_speed_m_s - 20.0) < 1e-9  # MPC_XY_VEL_MAX, clipped
    assert by["offboard loss → RTL"].state.mode is Mode.RTL and by["offboard loss → RTL"].state.failsafe_count == 1
    assert not by["land, disarm"].state.armed and by["land, disarm"].state.landed
    assert by["take-off"].state.mode is Mode.HOLD and abs(by["take-off"].state.altitude_m - 6.0) < 0.2
    assert by["rtl"].state.rtl_phase is not RtlPhase.CLIMB
    assert by["battery critical → land"].state.mode is Mode.LAND
    assert any("battery critical" in text for _sev, text in by["battery critical → land"].said)
    assert by["GCS loss → RTL"].state.mode is Mode.RTL and by["GCS loss → RTL"].state.datalink_lost
    assert by["ardupilot battery → RTL"].state.mode is Mode.RTL
    assert by["circle"].state.mode is Mode.OFFBOARD and by["circle"].state.failsafe_count == 0


def test_a_few_vehicles_step_alone_and_many_together():
    """Below PASS_MIN vehicles the pass costs more than it saves; the flight is the same."""
    from sitl.fleetstep import PASS_MIN
    from sitl.weather import WeatherConfig

    few = _vehicles()[:3]
    assert FleetStep(few).alone == few
    windy = [Vehicle(VehicleConfig(instance=i, weather=WeatherConfig(wind_speed_m_s=5.0)), lambda: 0.0) for i in range(2)]
    stepper = FleetStep(windy)
    assert stepper.alone == windy and stepper.air is None  # in weather too: each with its own air
    stepper.advance(0.02)
    assert all(v.state.t_s > 0.0 and v.env.truth_log for v in windy)
    many = [Vehicle(VehicleConfig(instance=i), lambda: 0.0) for i in range(PASS_MIN)]
    assert not FleetStep(many).alone and FleetStep(many).vehicles == many
