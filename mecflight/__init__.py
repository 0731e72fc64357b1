"""mecflight: plan multi-UAV MEC missions with JTORATC and fly them over MAVLink.

From Python (a notebook or a script) the four jobs are one import away::

    import mecflight

    scenario = mecflight.Scenario.default()                  # or .paper(), or .load("scenario.toml")
    plan = mecflight.plan(scenario, method="jtoratc", seed=0)
    plan.metrics.objective, plan.metrics.load_factor
    plan.save("plan.json")                                   # mecflight.load_plan("plan.json") reads it back
    check = mecflight.check_plan(plan)                       # recomputed metrics and every constraint
    table = mecflight.compare(scenario, seeds=3, out="results")
    front = mecflight.pareto(scenario, points=16, out="front")    # front.front: the non-dominated rows
    report = mecflight.fly(plan, speedup="max", out_dir="flight")  # or fly(plan, mecflight.FlyOptions(...))
    report.realized.objective, report.uavs[0].tracking_rms_m   # the typed report.json (report.report)
    files = mecflight.export_mission(plan, "missions", "qgc-plan")  # or "wpl": missions for QGC / MAVProxy

The CLI calls these same functions. The names are bound on first use, so
``import mecflight`` stays cheap (the CLI imports it for its version).
"""

from __future__ import annotations

import importlib
import warnings
from typing import Any

__version__ = "0.1.0"

# public name -> (module, attribute)
_API = {
    "Scenario": ("planner.scenario", "Scenario"),
    "Plan": ("planner.plan", "Plan"),
    "InputError": ("planner.errors", "InputError"),
    "PlanFailed": ("mecflight.planning", "PlanFailed"),
    "plan": ("mecflight.planning", "plan"),
    "check_plan": ("mecflight.planning", "check_plan"),
    "load_plan": ("planner.plan", "read_plan"),
    "compare": ("mecflight.sweeps", "compare"),
    "sweep": ("mecflight.sweeps", "sweep"),
    "pareto": ("mecflight.fronts", "pareto"),
    "fly": ("mecflight.flying", "fly"),
    "FlyOptions": ("mecflight.flying", "FlyOptions"),
    "trial": ("mecflight.trial", "trial"),
    "FlyReport": ("mecflight.report", "FlyReport"),
    "FlightReport": ("mecflight.report", "FlightReport"),
    "export_mission": ("mecflight.export", "export_mission"),
}

__all__ = ["__version__", *_API]

# old name -> its public replacement; kept for one release, with a DeprecationWarning
_DEPRECATED = {"evaluate": "check_plan"}


def __getattr__(name: str) -> Any:
    if name in _DEPRECATED:
        new = _DEPRECATED[name]
        warnings.warn(f"mecflight.{name} is deprecated; use mecflight.{new}", DeprecationWarning, stacklevel=2)
        return __getattr__(new)
    try:
        module, attribute = _API[name]
    except KeyError:
        raise AttributeError(f"module 'mecflight' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), attribute)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
