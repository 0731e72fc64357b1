"""The fleet step's shortcuts for a vehicle that follows its setpoint stream change nothing: setpoints delivered
as the link delivers them (``Vehicle.setpoint_local``: the state differs in its setpoints only, so the fleet keeps
the row's numbers and skips the per-vehicle questions), interleaved with mode commands, a parameter change and
the failsafes, fly to the bit as ``Vehicle.advance`` flies each vehicle alone."""

from __future__ import annotations

import math

from sitl import model
from sitl.fleetstep import FleetStep
from sitl.model import Mode, Setpoint
from sitl.vehicle import Vehicle
from tests.unit.test_fleet_step_still_air import DT, KINDS, _vehicles

_NAN = math.nan


def _send(v: Vehicle, sp: Setpoint) -> None:
    """``sp`` as a SET_POSITION_TARGET_LOCAL_NED's fields (type mask bits for the fields it leaves free)."""
    mask, values = 0, []
    for bit, x in enumerate((*sp.pos_ned_m, *sp.vel_ned_m_s, *sp.acc_ned_m_s2)):
        if x is None:
            mask |= 1 << bit
        values.append(_NAN if x is None else x)
    yaw, rate = sp.yaw_rad, sp.yaw_rate_rad_s
    mask |= (1024 if yaw is None else 0) | (2048 if rate is None else 0)
    v.setpoint_local(0, *values, 0.0 if yaw is None else yaw, 0.0 if rate is None else rate, mask, v.sysid, 1, 1)


def _prepare(vehicles: list[Vehicle]) -> list[Vehicle]:
    for v in vehicles:
        v.step_s = DT
        v.now_s = lambda v=v: v.state.t_s  # setpoints stamped with the vehicle's time
    return vehicles


def _fly(vehicles: list[Vehicle], seconds: float, stepper, probe=None) -> None:
    by = {name: v for (name, *_r), v in zip(KINDS, vehicles)}
    for k in range(int(round(seconds / DT))):
        for v, (_name, _p, _s, stream, stop) in zip(vehicles, KINDS):
            if stream is not None and k % 3 != 1 and (stop is None or v.state.t_s < stop):
                _send(v, stream(v.state.t_s))  # two setpoints between some steps, none between others
        if k == 300:
            by["circle"].command(176, 1, 4, 3)  # PX4 AUTO.LOITER: Hold
        if k == 340:
            by["circle"].command(176, 1, 6, 0)  # back to OFFBOARD
        if k == 420:
            assert by["velocity"].set_param("MPC_XY_VEL_MAX", 5.0)
        if k == 500:
            by["acceleration"].state = model.accept_setpoint(by["acceleration"].state, KINDS[2][3](k * DT))
        stepper()
        if probe is not None:
            probe()


def test_following_rows_fly_as_each_vehicle_alone():
    alone, fleet = _prepare(_vehicles()), _prepare(_vehicles())
    stepper = FleetStep(list(reversed(fleet)), pass_min=1)
    following = []
    _fly(alone, 16.0, lambda: [v.advance(DT) for v in alone])
    _fly(fleet, 16.0, lambda: stepper.advance(DT), lambda: following.append(int(stepper._follow.sum())))
    for (name, *_rest), a, f in zip(KINDS, alone, fleet):
        assert f.state == a.state, name
        assert f.seen == a.seen and f.said == a.said, name
        assert f.drops.as_dict() == a.drops.as_dict(), name
    by = {name: v for (name, *_r), v in zip(KINDS, fleet)}
    assert max(following) >= 5  # the shortcut was taken, by most of the streaming vehicles at once
    assert by["circle"].state.mode is Mode.OFFBOARD and by["circle"].state.failsafe_count == 0
    assert by["offboard loss → RTL"].state.mode is Mode.RTL
    assert by["GCS loss → RTL"].state.mode is Mode.RTL and by["GCS loss → RTL"].state.datalink_lost
    assert by["battery critical → land"].state.mode is Mode.LAND
    assert 4.9 < by["velocity"].state.horizontal_speed_m_s <= 5.0 + 1e-9  # the new MPC_XY_VEL_MAX holds
