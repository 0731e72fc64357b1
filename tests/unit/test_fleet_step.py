"""The fleet step (sitl.fleetstep, sitl.airfleet) flies every vehicle as it flies stepped alone."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from sitl import model
from sitl.config import VehicleConfig
from sitl.fleetstep import FleetStep
from sitl.model import Mode, Setpoint
from sitl.sensors import GpsConfig, GpsDropout, GpsGlitch
from sitl.vehicle import Vehicle
from sitl.weather import Gust, WeatherConfig

DT = 0.02
WIND = WeatherConfig(wind_speed_m_s=8.0, wind_from_deg=270.0, turbulence="moderate")
GPS = GpsConfig(noise_m=0.5, bias_m=1.0, velocity_noise_m_s=0.1)


def _configs() -> list[VehicleConfig]:
    """Weather and sensors of every kind: plain, gusts, a glitch and a dropout, weather alone, sensors alone,
    severe turbulence by σ, and one vehicle in still air (which steps alone)."""
    kinds = [
        dict(weather=WIND, gps=GPS),
        dict(weather=replace(WIND, gusts=(Gust(at_s=2.0, peak_m_s=12.0, duration_s=3.0, from_deg=90.0),)), gps=GPS),
        dict(weather=WIND, gps=replace(GPS, glitches=(GpsGlitch(3.0, (20.0, -5.0)),),
                                       dropouts=(GpsDropout(6.0, 2.5),))),
        dict(weather=WIND),
        dict(gps=GPS),
        dict(weather=WeatherConfig(turbulence_sigma_m_s=3.0), gps=replace(GPS, bias_tau_s=5.0)),
        dict(),
        dict(weather=WIND, gps=GPS),  # lands and disarms: the ground and the touch-down
    ]
    return [VehicleConfig(instance=i, world_seed=7, param_defaults={"COM_OF_LOSS_T": 5.0}, **kw)
            for i, kw in enumerate(kinds)]


def _vehicles(configs: list[VehicleConfig]) -> list[Vehicle]:
    out = []
    for c in configs:
        v = Vehicle(c, lambda: 0.0)
        landing = c.instance == 7
        v.state = replace(v.state, armed=True, landed=False, pos_ned_m=(0.0, 0.0, -3.0 if landing else -30.0),
                          hold_ned_m=(0.0, 0.0, -3.0 if landing else -30.0),
                          mode=Mode.LAND if landing else Mode.OFFBOARD)
        if v.env is not None:
            v.env.mission_origin_s = 0.0
        out.append(v)
    return out


def _setpoint(t_s: float) -> Setpoint:
    """A 20 m/s circle of radius 150 m with its feed-forward, yawing along."""
    w = 20.0 / 150.0
    c, s = math.cos(w * t_s), math.sin(w * t_s)
    return Setpoint(t_s, (150.0 * c - 150.0, 150.0 * s, -30.0), (-20.0 * s, 20.0 * c, 0.0),
                    (-20.0 * w * c, -20.0 * w * s, 0.0), yaw_rad=w * t_s + math.pi / 2)


def _fly(vehicles: list[Vehicle], steps: int, stepper) -> None:
    for k in range(steps):
        for v in vehicles:
            if k % 3 == 0 and v.state.mode is Mode.OFFBOARD:
                v.state = model.accept_setpoint(v.state, _setpoint(v.state.t_s))
        stepper(k)


def _compare(alone: Vehicle, fleet: Vehicle) -> None:
    a, f = alone.state, fleet.state
    assert (a.mode, a.armed, a.landed, a.failsafe_count, a.position_failsafe) == \
        (f.mode, f.armed, f.landed, f.failsafe_count, f.position_failsafe)
    for name in ("pos_ned_m", "vel_ned_m_s", "acc_ned_m_s2", "vel_integral_ned_m_s2"):
        assert getattr(f, name) == pytest.approx(getattr(a, name), rel=1e-9, abs=1e-9), name
    assert (f.energy_used_j, f.charge_used_c, f.yaw_rad) == pytest.approx((a.energy_used_j, a.charge_used_c, a.yaw_rad),
                                                                          rel=1e-9, abs=1e-9)
    assert fleet.seen.pos_ned_m == pytest.approx(alone.seen.pos_ned_m, rel=1e-9, abs=1e-9)
    assert fleet.seen.vel_ned_m_s == pytest.approx(alone.seen.vel_ned_m_s, rel=1e-9, abs=1e-9)
    if alone.env is not None:
        assert len(fleet.env.truth_log) == len(alone.env.truth_log)
        assert np.allclose(fleet.env.truth_log, alone.env.truth_log, rtol=1e-9, atol=1e-9)
        assert fleet.env.wind_ned_m_s == pytest.approx(alone.env.wind_ned_m_s, rel=1e-9, abs=1e-9)
        assert fleet.env.wind_max_m_s == pytest.approx(alone.env.wind_max_m_s, rel=1e-9)
        assert fleet.env.wind_mean_ned_m_s == pytest.approx(alone.env.wind_mean_ned_m_s, rel=1e-9, abs=1e-12)
        assert fleet.env.air.position_ok == alone.env.air.position_ok


def test_the_fleet_step_equals_each_vehicle_stepped_alone_in_any_order():
    """Same seeds, same noise streams: each vehicle draws from its own generator, so neither the fleet's size
    nor its order changes what a vehicle meets; 12 s of flight through gusts, a glitch, a dropout (and the
    position failsafe it trips), a landing and an auto-disarm."""
    configs = _configs()
    alone = _vehicles(configs)
    fleet = _vehicles(configs)
    stepper = FleetStep(list(reversed(fleet)), pass_min=1)  # in the pass, however few
    steps = int(12.0 / DT)
    _fly(alone, steps, lambda k: [v.advance(DT) for v in alone])
    _fly(fleet, steps, lambda k: stepper.advance(DT))
    for a, f in zip(alone, fleet):
        _compare(a, f)
    assert fleet[2].state.position_failsafe and fleet[2].state.mode is Mode.LAND  # the dropout tripped it
    assert not fleet[7].state.armed and fleet[7].state.landed  # landed and disarmed
    assert fleet[1].env.wind_max_m_s > 12.0  # met the gust
    assert fleet[6].state == alone[6].state  # still air steps alone: the ideal point mass to the bit


def test_a_vehicle_joins_the_fleet_where_it_left_off():
    """Stepped alone for a while, then by a fleet: the fleet takes over its turbulence, bias and noise buffer."""
    configs = _configs()[:2]
    alone, both = _vehicles(configs), _vehicles(configs)
    steps = int(3.0 / DT)
    _fly(alone, 2 * steps, lambda k: [v.advance(DT) for v in alone])
    _fly(both, steps, lambda k: [v.advance(DT) for v in both])
    stepper = FleetStep(both, pass_min=1)
    _fly(both, steps, lambda k: stepper.advance(DT))
    for a, f in zip(alone, both):
        _compare(a, f)


def test_an_attached_environment_refuses_to_step_itself():
    v = _vehicles(_configs()[:1])[0]
    FleetStep([v], pass_min=1)
    with pytest.raises(RuntimeError, match="fleet"):
        v.advance(DT)


# SET_POSITION_TARGET_LOCAL_NED type masks: what each setpoint leaves free (ignored bits)
_FULL, _VEL_ONLY, _POS_ONLY, _ACC_ONLY, _POS_VEL, _YAW_RATE = 0, 1 | 2 | 4 | 448, 8 | 16 | 32 | 448, 63, 448, 1024


@pytest.mark.parametrize("landing", [False, True], ids=["all-offboard", "one-landing"])
def test_still_air_setpoints_of_every_kind_and_the_battery_failsafe_fly_as_alone_to_the_bit(landing):
    """In still air the fleet's pass is the single step's arithmetic: setpoints that leave a position, a velocity
    or an acceleration free (the references' general path), one vehicle switching between a full and a
    velocity-only setpoint every second, batteries crossing the low, critical and emergency levels (the
    failsafe's gate), and a landing and an auto-disarm (whose other mode, then parking, leave the pass to a
    subset of its rows): every state equal to the one stepped alone."""
    now = [0.0]
    masks = [_FULL, _VEL_ONLY, _POS_ONLY, _ACC_ONLY, _POS_VEL, _YAW_RATE, _FULL, _FULL] + ([None] if landing else [])

    def vehicles() -> list[Vehicle]:
        out = []
        for i, mask in enumerate(masks):
            v = Vehicle(VehicleConfig(instance=i, param_defaults={"COM_LOW_BAT_ACT": 3.0, "BAT1_CAPACITY": 200.0}),
                        lambda: now[0])
            e_j = v.inputs.params.battery_energy_j
            landing = mask is None
            v.state = replace(v.state, armed=True, landed=False, pos_ned_m=(0.0, 5.0 * i, -3.0 if landing else -30.0),
                              hold_ned_m=(0.0, 5.0 * i, -3.0 if landing else -30.0),
                              mode=Mode.LAND if landing else Mode.OFFBOARD,
                              energy_used_j=(0.84 if i in (6, 7) else 0.0) * e_j)
            out.append(v)
        return out

    def fly(vs: list[Vehicle], advance) -> None:
        for k in range(int(15.0 / DT)):
            now[0] = t = k * DT
            for i, (v, mask) in enumerate(zip(vs, masks)):
                if mask is None or k % 5 not in (0, 2):  # 20 Hz on the 50 Hz grid
                    continue
                if i == 7 and int(t) % 2:
                    mask = _VEL_ONLY
                sp = _setpoint(t)
                v.setpoint_local(int(t * 1000), *sp.pos_ned_m[:2], sp.pos_ned_m[2], *sp.vel_ned_m_s, *sp.acc_ned_m_s2,
                                 sp.yaw_rad, 0.3, mask, v.sysid, 1, 1)
            advance()

    alone, fleet = vehicles(), vehicles()
    stepper = FleetStep(fleet, pass_min=1)
    fly(alone, lambda: [v.advance(DT) for v in alone])
    fly(fleet, lambda: stepper.advance(DT))
    for a, f in zip(alone, fleet):
        assert f.state == a.state
        assert f.drops.bad_setpoint == 0
    assert {fleet[6].state.battery_level, fleet[7].state.battery_level} >= {3}  # past the emergency level
    assert fleet[6].state.mode is not Mode.OFFBOARD  # the battery failsafe acted
    if landing:
        assert not fleet[8].state.armed and fleet[8].state.landed  # landed and disarmed
    assert fleet[1].state.pos_ned_m != alone[0].state.pos_ned_m  # the kinds fly differently
