"""Fast paths of the planner against their readable definitions, float for float."""

import numpy as np
import pytest

from planner.model import queued_finish_reference, queued_finish_s
from planner.scenario import Scenario


def _random_bookings(rng, n_slot, n_user, n_uav, shares):
    work = np.where(rng.random((n_slot, n_user)) < 0.7, rng.uniform(1e9, 6e9, (n_slot, n_user)), 0.0)
    choice = rng.integers(-1, n_uav, (n_slot, n_user))
    offload = np.zeros((n_slot, n_user, n_uav), bool)
    n_idx, u_idx = np.nonzero(choice >= 0)
    offload[n_idx, u_idx, choice[n_idx, u_idx]] = True
    cpu = np.where(offload, rng.choice(shares, (n_slot, n_user, n_uav)), 0.0)
    trans = np.where(offload, rng.uniform(0.0, 3.0, (n_slot, n_user, n_uav)), 0.0)
    return work, offload, cpu, trans


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("shares", [[1.2e9], [1.2e9, 2.0e9], [1.2e9, 0.6e9, 0.4e9, 0.9e9], [0.6e9]])
def test_queued_finish_equals_one_admit_per_task(seed, shares):
    s = Scenario.default()
    rng = np.random.default_rng(seed)
    work, offload, cpu, trans = _random_bookings(rng, 12, 9, 3, shares)
    fast = queued_finish_s(s, work, offload, cpu, trans)
    slow = queued_finish_reference(s, work, offload, cpu, trans)
    assert np.array_equal(fast, slow, equal_nan=True)
    assert np.isfinite(fast[work > 0]).all()


def test_a_settled_sca_call_repeats_its_last_solve_and_run_bcd_skips_it(monkeypatch):
    """Where the SCA stopped for want of a predicted gain at the full region, calling it again on its
    own output solves once and stops there; JTORATC skips that call and plans the same ρ."""
    from dataclasses import replace

    import planner.jtoratc as jt
    from planner.instance import generate_instance
    from planner.trajectory import optimise_trajectory

    s = Scenario.default().replace(time={"n_slots": 25, "horizon_s": 50.0})
    inst = generate_instance(s, 1)
    plan = jt.plan_jtoratc(s, inst)
    calls = []

    def never_settled(*args, **kwargs):
        out = optimise_trajectory(*args, **kwargs)
        calls.append(out)
        return replace(out, settled=False)

    monkeypatch.setattr(jt, "optimise_trajectory", never_settled)
    unskipped = jt.plan_jtoratc(s, inst)
    assert any(c.settled for c in calls)
    assert plan.sca_iterations < unskipped.sca_iterations
    assert plan.metrics.objective == pytest.approx(unskipped.metrics.objective, rel=1e-9)
    for settled in (c for c in calls if c.settled):
        again = optimise_trajectory(s, inst, settled.decisions)
        assert (again.iterations, again.settled) == (1, True)
        assert again.objective == pytest.approx(settled.objective, rel=1e-9)
        if settled.accepted < settled.iterations:  # the last step was rejected: a new call repeats it
            assert again.accepted == 0 and again.objective == settled.objective


@pytest.mark.parametrize("n_uav, n_user, strategy", [(4, 16, "search"), (2, 8, "exact")])
def test_queued_jtoratc_proposes_the_per_slot_start_and_plans_the_same(n_uav, n_user, strategy, monkeypatch):
    """Under queued compute neither the per-slot local search nor the exact DP runs (their A is re-shared by
    the queued rule); a plan with them has the same ρ."""
    import planner.jtoratc as jt
    from planner.instance import generate_instance
    from planner.offloading import Strategy

    s = Scenario.default().replace(uav={"count": n_uav}, users={"count": n_user, "task_probability": 0.6},
                                   time={"n_slots": 20, "horizon_s": 40.0})
    assert jt.resolve_strategy(s, Strategy.AUTO) is Strategy(strategy)
    inst = generate_instance(s, 0)
    refined = jt.run_bcd(s, inst, jt.Blocks("jtoratc", jt.optimal_offload(Strategy(strategy)), jt._kkt,
                                            final_offload=True, queued=jt.QueuedProposal.EVERY_CONCURRENCY,
                                            drop_losing_offload=True))
    for name in ("local_search", "exact_offloading"):
        monkeypatch.setattr(jt, name, lambda *a, **k: pytest.fail("per-slot refinement under queued compute"))
    plan = jt.plan_jtoratc(s, inst)
    assert plan.metrics.objective == refined.metrics.objective
