"""The default rerun layout of the recordings."""

from __future__ import annotations

from typing import Any, Literal

from mecflight.viz.style import TIMELINE

__all__ = ["make_blueprint"]


def make_blueprint(layout: Literal["plan", "flight"] = "flight") -> Any:
    """The default layout: the 3-D world on the left, metrics on the right, time panel on mission_time."""
    import rerun.blueprint as rrb

    world = rrb.Spatial3DView(name="World (x east, y north, z up) [m]", origin="/world")
    planned = [
        rrb.TimeSeriesView(name="Delay per slot [s]", origin="/metrics/delay_s"),
        rrb.TimeSeriesView(name="UAV energy per slot [J]", origin="/metrics/uav_energy_j"),
        rrb.TimeSeriesView(name="Offloaded bits per slot", origin="/metrics/offloaded_bits"),
    ]
    objective = [
        rrb.BarChartView(name="Objective per outer iteration", origin="/plan/objective_per_iteration"),
        rrb.TimeSeriesView(name="Objective (timeline: iteration)", origin="/metrics/objective"),
    ]
    summary = rrb.TextDocumentView(name="Plan", origin="/plan/summary")
    if layout == "plan":
        right = rrb.Vertical(rrb.Tabs(*planned), rrb.Tabs(*objective), summary, row_shares=[2, 1, 1])
    elif layout == "flight":
        known = ["/metrics/objective", "/metrics/delay_s", "/metrics/uav_energy_j", "/metrics/offloaded_bits",
                 "/metrics/tracking_error_m/**", "/metrics/queue/**"]
        live = rrb.TimeSeriesView(name="Live metrics", origin="/metrics",
                                  contents=["+ $origin/**", *(f"- {p}" for p in known)])
        right = rrb.Vertical(
            rrb.TimeSeriesView(name="Tracking error [m]", origin="/metrics/tracking_error_m"),
            rrb.TimeSeriesView(name="Queue length [tasks]", origin="/metrics/queue"),
            rrb.Tabs(live, *planned),
            rrb.Tabs(rrb.TextLogView(name="Events", origin="/events"), summary, *objective),
            row_shares=[1, 1, 1, 1],
        )
    else:
        raise ValueError(f"layout must be 'plan' or 'flight', got {layout!r}")
    return rrb.Blueprint(
        rrb.Horizontal(world, right, column_shares=[3, 2]),
        rrb.TimePanel(timeline=TIMELINE, state="expanded"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )


# --------------------------------------------------------------------------- recorders
