"""The checker catches each kind of violation it claims, and passes the reference loop."""

import dataclasses

import numpy as np
import pytest

from planner.constraints import FAMILIES, check_constraints
from planner.instance import generate_instance
from planner.local import plan_local
from planner.scenario import Scenario


@pytest.fixture(scope="module")
def base():
    s = Scenario.paper()  # the per-slot CPU sum is a constraint of the paper's model only
    inst = generate_instance(s, 5)
    return s, inst, plan_local(s, inst).decisions


def test_reference_loop_is_feasible(base):
    s, inst, d = base
    report = check_constraints(s, inst, d)
    assert report.ok, [str(v) for v in report.violations]
    assert set(report.worst) == set(FAMILIES)


def _with(d, **arrays):
    return dataclasses.replace(d, **{k: v for k, v in arrays.items()})


def _offload_one(s, inst, d, n=3, u=0, m=0, cpu=6e8):
    off = d.offload.copy()
    cpu_hz = d.cpu_hz.copy()
    off[n, u, m] = True
    cpu_hz[n, u, m] = cpu
    return off, cpu_hz


def _mutations(s, inst, d):
    pos, vel, acc = d.pos_m.copy(), d.vel_m_s.copy(), d.acc_m_s2.copy()
    out = {"no_fly": d}  # the trajectory as it is, with a zone put on it (test_each_family_is_caught)
    v = vel.copy(); v[0, 5] *= 0.5
    out["speed_min"] = _with(d, vel_m_s=v)
    v = vel.copy(); v[0, 5] *= 4
    out["speed_max"] = _with(d, vel_m_s=v)
    a = acc.copy(); a[1, 7] = [6.0, 0.0]
    out["accel_max"] = _with(d, acc_m_s2=a)
    a = acc.copy(); a[1, 7] = [4.0, 0.0]; a[1, 8] = [-4.0, 0.0]
    out["accel_jump"] = _with(d, acc_m_s2=a)
    p = pos.copy(); p[0, 10] += [3.0, 0.0]
    out["dynamics"] = _with(d, pos_m=p)
    p = pos.copy(); p[0, 10] += [500.0, 0.0]
    out["slot_distance"] = _with(d, pos_m=p)
    p = pos.copy(); p[1, 12] = p[0, 12] + [1.0, 0.0]
    out["separation"] = _with(d, pos_m=p)
    p = pos.copy(); p[0, -1] += [5.0, 0.0]
    out["periodic"] = _with(d, pos_m=p)
    p = pos.copy(); p[0, 20] = [-50.0, 100.0]
    out["area"] = _with(d, pos_m=p)
    off, cpu = _offload_one(s, inst, d, m=0)
    off[3, 0, 1] = True; cpu[3, 0, 1] = 6e8
    out["single_uav"] = _with(d, offload=off, cpu_hz=cpu)
    off, cpu = d.offload.copy(), d.cpu_hz.copy()
    off[4, :5, 0] = True; cpu[4, :5, 0] = 2e8
    out["capacity"] = _with(d, offload=off, cpu_hz=cpu)
    off, cpu = d.offload.copy(), d.cpu_hz.copy()
    off[4, :2, 0] = True; cpu[4, :2, 0] = 7e8
    out["cpu_sum"] = _with(d, offload=off, cpu_hz=cpu)
    off, cpu = _offload_one(s, inst, d, cpu=0.0)
    out["cpu_share"] = _with(d, offload=off, cpu_hz=cpu)
    off, cpu = _offload_one(s, inst, d, n=6, u=1)
    out["offload_deadline"] = _with(d, offload=off, cpu_hz=np.where(off, 1e6, 0.0))  # 1 MHz: hopelessly late
    return out


@pytest.mark.parametrize("family", [f for f in FAMILIES if f != "offload_without_task"])
def test_each_family_is_caught(base, family):
    s, inst, d = base
    if family == "accel_jump":
        # With the defaults 0.5·j_max·dt = 20 m/s² > 2·a_max, so only a softer jerk limit can bind.
        s = s.replace(uav={"jerk_max_m_s3": 2.0, "start_pos_m": list(s.uav.start_pos_m)})
    if family == "no_fly":
        s = s.replace(no_fly=[{"center_m": d.pos_m[0, 10].tolist(), "radius_m": 5.0, "margin_m": 0.0}])
    report = check_constraints(s, inst, _mutations(s, inst, d)[family])
    caught = {v.family for v in report.violations}
    assert family in caught, (family, [str(v) for v in report.violations])


def test_offload_without_task_is_caught(base):
    s, inst, d = base
    inst2 = dataclasses.replace(inst, task_bits=inst.task_bits.copy())
    inst2.task_bits[3, 0] = 0.0
    off, cpu = _offload_one(s, inst2, d)
    report = check_constraints(s, inst2, _with(d, offload=off, cpu_hz=cpu))
    assert "offload_without_task" in {v.family for v in report.violations}


def test_violation_names_where(base):
    s, inst, d = base
    report = check_constraints(s, inst, _mutations(s, inst, d)["speed_max"])
    assert report.first().where == "uav 0, slot 5"


def test_queued_model_lets_a_slots_shares_exceed_f_max_but_not_a_task_share(base):
    """Under the queued model the tasks of a slot run one after another: the slot sum is no constraint."""
    s, inst, d = base
    queued = s.replace(compute={"occupancy": "queued"})
    off, cpu = _offload_one(s, inst, d, n=3, u=0, m=0, cpu=s.uav.cpu_max_hz)
    off, cpu = _offload_one(s, inst, _with(d, offload=off, cpu_hz=cpu), n=3, u=1, m=0, cpu=s.uav.cpu_max_hz)
    both = _with(d, offload=off, cpu_hz=cpu)
    assert "cpu_sum" in {v.family for v in check_constraints(s, inst, both).violations}
    assert "cpu_sum" not in {v.family for v in check_constraints(queued, inst, both).violations}
    cpu[3, 1, 0] = 2 * s.uav.cpu_max_hz
    assert "cpu_share" in {v.family for v in check_constraints(queued, inst, _with(d, offload=off, cpu_hz=cpu)).violations}
