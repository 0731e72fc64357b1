"""``mecflight view DIR/pareto.csv``: a Pareto front in rerun, one plan per step of a timeline.

The timeline ``front_point`` walks the non-dominated plans in order of total
delay. At each step the recording shows

* ``front/points``: every front plan as a point on normalised axes
  (x delay, y deadline misses, z offloaded data, each scaled to [0, 100] over
  the front), the selected one large and red;
* ``world/...``: the selected plan's users and UAV trajectories (at altitude);
* ``metrics/*``: delay, UAV energy, offloaded bits and misses of each front
  plan along the timeline, so scrubbing shows the trade-off;
* ``front/selected``: a text card with the plan's weights, bound, metrics
  and its file (for ``mecflight fly``).

Sinks as for plans (``spawn``, ``serve``, ``save:PATH.rrd``); rerun is imported
when the command runs.
"""

from __future__ import annotations

import os
import sys
import time
import uuid
from pathlib import Path
from typing import Callable

import numpy as np

from planner.errors import InputError
from planner.plan import read_plan

from mecflight.fronts import read_points
from mecflight.viz import parse_sink, uav_color

__all__ = ["FRONT_TIMELINE", "front_blueprint", "view_front"]

FRONT_TIMELINE = "front_point"
_AXES = (("delay_s", 1.0), ("deadline_misses", 1.0), ("offloaded_bits", 1.0))


def _plan_path(csv_path: Path, text: str) -> Path:
    """A row's plan path as written (relative to where pareto ran), else relative to the CSV's directory."""
    direct = Path(text)
    if direct.exists():
        return direct
    beside = csv_path.parent / "plans" / direct.name
    if beside.exists():
        return beside
    raise InputError(str(csv_path), "plan", f"{text}: no such plan file (moved the directory?)")


def front_blueprint():
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(rrb.Spatial3DView(name="Front (x delay, y misses, z offloaded; normalised 0–100)",
                                           origin="/front", contents=["+ /front/points/**"]),
                         rrb.Spatial3DView(name="Selected plan (x east, y north, z up) [m]", origin="/world"),
                         row_shares=[1, 1]),
            rrb.Vertical(rrb.TimeSeriesView(name="Delay [s]", origin="/metrics/delay_s"),
                         rrb.TimeSeriesView(name="Deadline misses", origin="/metrics/deadline_misses"),
                         rrb.TimeSeriesView(name="Offloaded bits", origin="/metrics/offloaded_bits"),
                         rrb.TimeSeriesView(name="UAV energy [J]", origin="/metrics/uav_energy_j"),
                         rrb.TextDocumentView(name="Selected plan", origin="/front/selected")),
            column_shares=[3, 2]),
        rrb.TimePanel(timeline=FRONT_TIMELINE, state="expanded"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )


def _card(row: dict, plan_path: Path) -> str:
    bound = "—" if row["miss_bound"] != row["miss_bound"] else f"{row['miss_bound']:g}"
    lines = [
        ("point", f"{row['point']} ({row['kind']})"),
        ("weights delay / energy / bits / miss", " / ".join(f"{row[c]:.3g}" for c in ("w_delay", "w_energy",
                                                                                     "w_bits", "w_miss"))),
        ("ε on misses", bound),
        ("total delay", f"{row['delay_s']:.6g} s"),
        ("UAV energy", f"{row['uav_energy_j']:.6g} J"),
        ("offloaded", f"{row['offloaded_bits']:.6g} bit"),
        ("deadline misses", f"{row['deadline_misses']:g}"),
        ("objective (its own weights)", f"{row['objective']:.6g}"),
        ("plan file", f"`{plan_path}` — `mecflight fly {plan_path}`"),
    ]
    return "## Front plan\n\n| | |\n|---|---|\n" + "\n".join(f"| {k} | {v} |" for k, v in lines) + "\n"


def _log(rec, rows: list[dict], paths: list[Path]) -> None:
    import rerun as rr

    values = np.array([[r[c] * s for c, s in _AXES] for r in rows], dtype=float)  # (n, 3)
    lo, hi = values.min(axis=0), values.max(axis=0)
    xyz = np.where(hi > lo, 100.0 * (values - lo) / np.where(hi > lo, hi - lo, 1.0), 50.0)
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rec.log("front", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    for i, (row, path) in enumerate(zip(rows, paths)):
        plan = read_plan(path)
        rec.set_time(FRONT_TIMELINE, sequence=i)
        colours = np.tile(np.array([[150, 150, 150]], dtype=np.uint8), (len(rows), 1))
        colours[i] = (214, 39, 40)
        radii = np.full(len(rows), 1.2)
        radii[i] = 3.5
        rec.log("front/points", rr.Points3D(xyz, colors=colours, radii=radii,
                                            labels=[f"p{r['point']}" for r in rows]))
        sc, d = plan.scenario, plan.decisions
        users = np.column_stack([plan.instance.user_pos_m, np.zeros(len(plan.instance.user_pos_m))])
        rec.log("world/users", rr.Points3D(users, radii=12.0, colors=(60, 60, 60)))
        for m in range(d.pos_m.shape[0]):
            track = np.column_stack([d.pos_m[m], np.full(d.pos_m.shape[1], sc.uav.altitude_m)])
            rec.log(f"world/trajectories/uav{m}", rr.LineStrips3D([track], colors=[uav_color(m)], radii=4.0))
        for metric in ("delay_s", "uav_energy_j", "offloaded_bits", "deadline_misses"):
            rec.log(f"metrics/{metric}", rr.Scalars(float(row[metric])))
        rec.log("front/selected", rr.TextDocument(_card(row, path), media_type=rr.MediaType.MARKDOWN))


def view_front(csv_path: str | Path, sink: str, *, announce: Callable[[str], None] | None = None,
               wait: bool = True) -> int:
    """Log the front of ``csv_path`` (a pareto.csv) to ``sink``; returns the number of plans logged."""
    import rerun as rr

    spec = parse_sink(sink)  # bad specs fail before anything is read
    csv_path = Path(csv_path)
    rows = sorted(read_points(csv_path), key=lambda r: (r["delay_s"], r["point"]))
    if not rows:
        raise InputError(str(csv_path), "", "holds no front plan")
    paths = [_plan_path(csv_path, r["plan"]) for r in rows]
    if spec.kind == "spawn" and sys.platform.startswith("linux") and not (
            os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise InputError("rerun", "spawn", "no display for the native viewer (DISPLAY and WAYLAND_DISPLAY "
                         "are unset); use --rerun serve or --rerun save:PATH.rrd")
    rec = rr.RecordingStream("mecflight", recording_id=uuid.uuid4())
    blueprint = front_blueprint()
    if spec.kind == "save":
        rec.save(spec.path, default_blueprint=blueprint)
        message = f"rerun: recording to {spec.path}"
    elif spec.kind == "spawn":
        rec.spawn(default_blueprint=blueprint)
        message = "rerun: streaming to a native viewer"
    else:
        uri = rec.serve_grpc(default_blueprint=blueprint)
        rr.serve_web_viewer(connect_to=uri, open_browser=False)
        message = f"rerun: web viewer serving {uri}"
    rec.send_recording_name(f"Pareto front {csv_path}")
    if announce is not None:
        announce(message)
    _log(rec, rows, paths)
    rec.flush()
    if spec.kind == "serve" and wait:
        if announce is not None:
            announce("serving; press Ctrl-C to stop")
        try:
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            pass
    rec.disconnect()
    return len(rows)
