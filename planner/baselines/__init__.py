"""The paper's six baselines (§V-A) as planning methods; see :mod:`planner.baselines.plans`."""

from planner.baselines.plans import (
    plan_erjotc,
    plan_joract,
    plan_jorapt,
    plan_mojratc,
    plan_nojratc,
    plan_rojratc,
)

__all__ = ["plan_erjotc", "plan_joract", "plan_jorapt", "plan_mojratc", "plan_nojratc", "plan_rojratc"]
