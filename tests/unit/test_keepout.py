"""No-fly zones: the keep-out geometry (planner.keepout), the SCA step's rows against the cvxpy reference, the
checker's no_fly family and the [[no_fly]] scenario tables."""

import hashlib
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mecflight.cli import main as cli_main
from planner.constraints import check_constraints
from planner.cvx_reference import sca_step_cvxpy
from planner.errors import InputError
from planner.instance import generate_instance
from planner.keepout import hull_rows, point_clearance_m, segment_clearance_m, trajectory_clearance
from planner.model import Decisions, objective_weights
from planner.reference import reference_loop
from planner.scenario import NoFlyZone, Scenario, load_scenario
from planner.trajectory import StepStatus, step_problem, optimise_trajectory, solve_step

CIRCLE = NoFlyZone(center_m=(0.0, 0.0), radius_m=50.0, margin_m=10.0)
SQUARE = NoFlyZone(polygon_m=((-40.0, -30.0), (40.0, -30.0), (40.0, 30.0), (-40.0, 30.0)), margin_m=5.0)
TRIANGLE = NoFlyZone(polygon_m=((0.0, 60.0), (-50.0, -20.0), (45.0, -35.0)), margin_m=0.0)  # clockwise
ZONES = [CIRCLE, SQUARE, TRIANGLE]


def test_point_and_segment_clearances_against_dense_sampling():
    rng = np.random.default_rng(0)
    a = rng.uniform(-150, 150, (400, 2))
    b = a + rng.uniform(-120, 120, (400, 2))
    t = np.linspace(0, 1, 4001)
    for zone in ZONES:
        exact = segment_clearance_m(zone, a, b)
        pts = a[:, None] + t[None, :, None] * (b - a)[:, None]
        sampled = point_clearance_m(zone, pts.reshape(-1, 2)).reshape(len(a), -1).min(axis=1)
        # sampling can only miss the minimum (by at most half a sample step, 0.03 m)
        assert np.all(exact <= sampled + 1e-9) and np.all(sampled - exact <= 0.05)
    assert point_clearance_m(CIRCLE, [[0.0, 0.0], [80.0, 0.0]]).tolist() == [-50.0, 30.0]
    assert point_clearance_m(SQUARE, [[0.0, 0.0], [43.0, 34.0]]) == pytest.approx([-30.0, 5.0])


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31), which=st.sampled_from([0, 1, 2]))
def test_a_point_that_meets_the_row_is_outside_the_grown_zone(seed, which):
    """The linearisation is an inner approximation: anything in the half-plane keeps the margin, and a slot whose
    three hull points meet it keeps the margin along its whole constant-acceleration curve."""
    zone = ZONES[which]
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-200, 200, (2, 6, 2))
    vel = rng.uniform(-30, 30, (2, 6, 2))
    unit, beta, slack = hull_rows(zone, pos, vel, 2.0)
    assert np.allclose(np.linalg.norm(unit, axis=-1), 1.0)
    x = rng.uniform(-300, 300, (500, 2))
    for u, b in zip(unit.reshape(-1, 2), beta.reshape(-1)):
        inside_row = x @ u >= b
        assert np.all(point_clearance_m(zone, x[inside_row]) >= zone.margin_m - 1e-9)
    # the curve q[n] + v[n]·s + a·s²/2 with a from the end points, where the slot meets its row
    dt, s = 2.0, np.linspace(0, 2.0, 201)
    acc = 2 * (pos[:, 1:] - pos[:, :-1] - vel[:, :-1] * dt) / dt**2
    curve = pos[:, :-1, None] + vel[:, :-1, None] * s[:, None] + 0.5 * acc[:, :, None] * s[:, None] ** 2
    ok = slack >= 0
    assert np.all(point_clearance_m(zone, curve[ok].reshape(-1, 2)) >= zone.margin_m - 1e-9)


def test_the_circle_row_is_the_tangent_where_the_hull_touches():
    """Exact at convergence: a straight slot tangent to the grown circle has slack 0 and the tangent as its row."""
    r = CIRCLE.radius_m + CIRCLE.margin_m
    pos = np.array([[[-30.0, r], [30.0, r]]])
    vel = np.array([[[30.0, 0.0], [30.0, 0.0]]])
    unit, beta, slack = hull_rows(CIRCLE, pos, vel, 2.0)
    assert unit[0, 0] == pytest.approx([0.0, 1.0]) and beta[0, 0] == pytest.approx(r) and abs(slack[0, 0]) < 1e-12


def _step_point(scenario):
    inst = generate_instance(scenario, 0)
    loop = reference_loop(scenario)
    shape = (scenario.time.n_slots, scenario.users.count, scenario.uav.count)
    off = np.zeros(shape, bool)
    return inst, Decisions(loop.pos_m, loop.vel_m_s, loop.acc_m_s2, off, np.zeros(shape))


def _pulled():
    """One UAV on a slow small loop, users to the east and no energy price: the step heads east, into a zone
    placed there (the loop itself clears it by 80 m)."""
    s = Scenario().replace(time={"horizon_s": 40.0, "n_slots": 20}, objective={"weight_energy": 0.0},
                           uav={"count": 1, "start_pos_m": [[800.0, 1200.0]], "speed_min_m_s": 5.0},
                           users={"count": 4, "pos_m": [[1300.0, 1200.0], [1350.0, 1300.0], [1300.0, 1100.0],
                                                        [1250.0, 1250.0]], "deadline_min_s": 30, "deadline_max_s": 40})
    inst, d = _step_point(s)
    n, u = np.nonzero(inst.task_bits > 0)
    off = np.zeros(d.offload.shape, bool)
    off[n, u, 0] = True
    d = Decisions(d.pos_m, d.vel_m_s, d.acc_m_s2, off, np.where(off, 3e8, 0.0))
    return s, inst, d


@pytest.mark.parametrize("zone", [{"center_m": [1000.0, 1200.0], "radius_m": 50.0, "margin_m": 10.0},
                                  {"polygon_m": [[960.0, 1150.0], [1040.0, 1150.0], [1040.0, 1260.0], [960.0, 1260.0]],
                                   "margin_m": 10.0}])
def test_the_step_keeps_out_and_matches_its_cvxpy_formulation(zone):
    s0, inst, d = _pulled()
    free = solve_step(s0, inst, d, 200.0)
    s = s0.replace(no_fly=[zone])
    assert trajectory_clearance(s.no_fly, free.decisions.pos_m).shortfall_m > 10.0  # unconstrained, it enters
    fast = solve_step(s, inst, d, 200.0)
    ref = sca_step_cvxpy(s, inst, d, 200.0)
    assert fast.status is StepStatus.SOLVED and ref.status == "optimal"
    assert fast.objective == pytest.approx(ref.objective, rel=1e-6)
    assert np.abs(fast.decisions.pos_m - ref.pos_m).max() <= 1.0
    clear = check_constraints(s, inst, fast.decisions).clearance
    assert clear.clearance_m >= clear.margin_m - 1e-3  # clear of the margin,
    assert clear.clearance_m <= clear.margin_m + 1.0  # and the zone binds
    assert "no_fly" not in {v.family for v in check_constraints(s, inst, fast.decisions).violations}


def test_the_sca_with_zones_stays_solved_and_clear():
    s0, inst, d = _pulled()
    s = s0.replace(no_fly=[{"center_m": [1000.0, 1200.0], "radius_m": 50.0, "margin_m": 10.0}])
    r = optimise_trajectory(s, inst, d)
    assert all(st is StepStatus.SOLVED for st in r.statuses)
    report = check_constraints(s, inst, r.decisions)
    assert report.ok and report.clearance.clearance_m >= 10.0 - 1e-3


def test_the_checker_flags_a_chord_through_a_zone_between_clear_points():
    s = Scenario().replace(time={"horizon_s": 40.0, "n_slots": 20})
    inst, d = _step_point(s)
    p = d.pos_m[0]
    mid = 0.5 * (p[4] + p[5])  # a zone between two slot points, both of which keep the margin
    radius = 0.3 * np.linalg.norm(p[5] - p[4])
    zone = NoFlyZone(center_m=tuple(mid.tolist()), radius_m=float(radius), margin_m=1.0)
    assert point_clearance_m(zone, p).min() > zone.margin_m
    report = check_constraints(Scenario(**{**s.__dict__, "no_fly": (zone,)}), inst, d)
    [bad] = [v for v in report.violations if v.family == "no_fly"]
    assert bad.where == "zone #1, uav 0, slots 4-5" and bad.amount == pytest.approx(radius + 1.0, rel=1e-6)


def test_zone_free_steps_are_bit_identical_to_before_zones():
    """The default scenario's reference loop and SCA step data, hashed as they were before zones existed (main at
    f1b5fbf). Update the digest only for a deliberate change of the step."""
    s = Scenario()
    inst = generate_instance(s, 0)
    loop = reference_loop(s)
    shape = (s.time.n_slots, s.users.count, s.uav.count)
    off = np.zeros(shape, bool)
    off[3, 2, 0] = off[10, 5, 1] = True
    d = Decisions(loop.pos_m, loop.vel_m_s, loop.acc_m_s2, off, np.where(off, 6e8, 0.0))
    (P, q, A, b, nz, nn, soc), _ = step_problem(s, inst, d, 200.0, objective_weights(s, inst))
    h = hashlib.sha256()
    for x in (loop.pos_m, loop.vel_m_s, P.toarray(), q, A.toarray(), b, np.array([nz, nn, *soc])):
        h.update(np.ascontiguousarray(x, dtype=float).tobytes())
    assert h.hexdigest() == "d6addfd44d772eccd8511add1a5df80f98c848efadcd52d8a4d52ad7b3069cd1"


def test_a_zone_out_of_reach_leaves_the_plan_bit_identical():
    from planner.jtoratc import plan_jtoratc

    s = Scenario().replace(time={"horizon_s": 40.0, "n_slots": 20}, users={"count": 4})
    far = s.replace(no_fly=[{"center_m": [2400.0, 2900.0], "radius_m": 50.0}])
    inst = generate_instance(s, 0)
    a, b = plan_jtoratc(s, inst), plan_jtoratc(far, inst)
    assert np.array_equal(a.decisions.pos_m, b.decisions.pos_m) and a.metrics.objective == b.metrics.objective


def test_the_reference_loop_turns_away_from_a_zone_on_it():
    s = Scenario()
    loop = reference_loop(s)
    on_it = tuple(loop.pos_m[0, 12].tolist())
    s2 = s.replace(no_fly=[{"center_m": list(on_it), "radius_m": 60.0}])
    loop2 = reference_loop(s2)
    assert trajectory_clearance(s2.no_fly, loop2.pos_m).shortfall_m <= 0
    assert all((hull_rows(z, loop2.pos_m, loop2.vel_m_s, s.time.slot_s)[2] >= 0).all() for z in s2.no_fly)


def test_scenario_zones_round_trip_and_hash():
    s = Scenario().replace(no_fly=[{"center_m": [1400.0, 1100.0], "radius_m": 150.0},
                                   {"polygon_m": [[1000.0, 1700.0], [1300.0, 1700.0], [1300.0, 2000.0]], "margin_m": 5.0}])
    assert s.no_fly[0].margin_m == 20.0 and s.no_fly[1].radius_m is None
    import tomllib

    from planner.scenario import scenario_from_dict
    assert scenario_from_dict(tomllib.loads(s.to_toml())) == s and hash(s) == hash(scenario_from_dict(s.to_dict()))
    assert "no_fly" not in Scenario().to_dict()


@pytest.mark.parametrize("table, words", [
    ("center_m = [800.0, 1200.0]\nradius_m = 10.0", "[[no_fly]] #1: covers UAV 1's start point (800, 1200)"),
    ("center_m = [1000.0, 1000.0]", "[[no_fly]] #1: give either center_m and radius_m"),
    ("polygon_m = [[0.0, 0.0], [100.0, 0.0]]", "[[no_fly]] #1 polygon_m: needs at least 3 vertices"),
    ("polygon_m = [[0.0, 0.0], [100.0, 0.0], [50.0, 10.0], [100.0, 100.0], [0.0, 100.0]]",
     "[[no_fly]] #1 polygon_m: is not convex"),
    ("center_m = [9000.0, 100.0]\nradius_m = 10.0", "[[no_fly]] #1: lies outside the area"),
    ("center_m = [100.0, 100.0]\nradius_m = -1.0", "[[no_fly]] #1 radius_m: must be > 0"),
    ("center_m = [100.0, 100.0]\nradius_m = 5.0\nmargin_m = -2.0", "[[no_fly]] #1 margin_m: must be >= 0"),
    ("center_m = [100.0]\nradius_m = 5.0", "[[no_fly]] #1 center_m: expected [x, y]"),
    ("centre_m = [100.0, 100.0]", "[[no_fly]] #1 centre_m: unknown key"),
    ("center_m = [100.0, 100.0]\nradius_m = \"big\"", "[[no_fly]] #1 radius_m: expected a number"),
])
def test_bad_zones_are_one_line_errors(tmp_path, capsys, table, words):
    path = tmp_path / "bad.toml"
    path.write_text(f"[[no_fly]]\n{table}\n")
    with pytest.raises(InputError) as err:
        load_scenario(path)
    assert str(err.value).startswith(f"{path}: ") and words in str(err.value)
    assert cli_main(["plan", str(path), "--method", "local", "-o", str(tmp_path / "p.json")]) == 2
    printed = capsys.readouterr()
    assert printed.out == "" and len(printed.err.strip().splitlines()) == 1 and words in printed.err
    assert not (tmp_path / "p.json").exists()


def test_a_bad_zone_from_the_console_script_is_one_line(tmp_path):
    """The in-process calls above run main(); once as a user runs it, in its own interpreter."""
    path = tmp_path / "bad.toml"
    path.write_text("[[no_fly]]\ncenter_m = [9000.0, 100.0]\nradius_m = 10.0\n")
    p = subprocess.run([sys.executable, "-m", "mecflight", "plan", str(path), "--method", "local", "-o",
                        str(tmp_path / "p.json")], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"{path}: [[no_fly]] #1: lies outside the area"), p.stderr
    assert not (tmp_path / "p.json").exists()


def test_the_second_zone_is_numbered_two(tmp_path):
    path = tmp_path / "two.toml"
    path.write_text("[[no_fly]]\ncenter_m = [300.0, 2800.0]\nradius_m = 50.0\n\n"
                    "[[no_fly]]\ncenter_m = [2000.0, 1000.0]\nradius_m = 5.0\n")
    with pytest.raises(InputError, match=r"\[\[no_fly\]\] #2: covers UAV 2's start point"):
        load_scenario(path)
