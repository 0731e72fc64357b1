"""rerun visualisation of plans and flights (docs/design.md §10).

The package: :mod:`~mecflight.viz.sinks` (where a recording goes, viewer
processes), :mod:`~mecflight.viz.style` (colours, timelines),
:mod:`~mecflight.viz.series` (a plan as per-slot series),
:mod:`~mecflight.viz.blueprint` (the layout) and :mod:`~mecflight.viz.recorder`
(the recorder, which starts nothing until opened).

One recorder per run. Build it from the ``--rerun`` sink spec and hand it to
whatever produces data::

    from mecflight.viz import make_recorder

    with make_recorder(args.rerun, layout="flight", announce=print) as rec:   # None -> NullRecorder
        rec.log_plan(plan, planned_links=False)        # once, before the live calls
        ...                                            # in the fly loop, per UAV, at 20 Hz:
        rec.log_setpoint(m, t_s, (x, y, z))            #   the setpoint just sent
        rec.log_flown(m, t_s, (x, y, z))               #   the telemetry position
        rec.log_tracking_error(m, t_s, err_m)
        ...                                            # from the dispatcher:
        rec.log_link(u, m, t_s)                        #   user u starts uploading to UAV m
        rec.log_link(u, None, t_s)                     #   the upload ended
        rec.log_queue(m, t_s, n_tasks)
        rec.log_metric("task_delay_s", t_s, delay_s)   # -> metrics/task_delay_s
        rec.log_event(t_s, "UAV 0: OFFBOARD")          # -> events (text log)
    # leaving the block = rec.close(): flush and finish the sink

Sinks (``make_recorder(spec)``):
  ``None``            :class:`NullRecorder`; every method is an empty function, rerun
                      is not even imported. ``rec.enabled`` is False so callers can
                      skip computing what they would log.
  ``"spawn"``         the native viewer shipped in the rerun-sdk wheel, bound to
                      127.0.0.1:9876 (an already running viewer there is reused).
                      Needs a display; without one this is an :class:`InputError`
                      naming the alternatives, raised before anything is logged.
  ``"serve"``         the bundled web viewer on localhost: a ``rerun --serve-web
                      --bind 127.0.0.1`` child process (the SDK's own serve_grpc binds
                      0.0.0.0), ports 9090 (HTTP) and 9876 (gRPC) or free ones if
                      taken. ``rec.url`` is the address to open; ``rec.wait()`` blocks
                      until Ctrl-C so late viewers can still connect; ``close()``
                      stops the server.
  ``"save:PATH.rrd"`` a recording file, opened later with ``rerun PATH.rrd``.

Every sink gets the blueprint of :func:`make_blueprint` with the recording.

Frames and times. Positions are in the area frame: x east, y north, z up,
metres, z = height above the ground (the plan flies at ``scenario.uav.altitude_m``).
Telemetry in LOCAL_NED must be converted before logging. ``t_s`` is on the
``mission_time`` timeline: seconds on the plan's clock, slot n starts at
``n * scenario.time.slot_s``; take-off and run-up may use negative times.
UAVs are identified by their 0-based index (an ``int``; a ``str`` also works),
users by their 0-based index.

Entities:
  world                           view coordinates (right-handed, z up)
  world/area                      the area outline at z = 0 (static)
  world/users/<u>                 ground point (static); colour over mission_time:
                                  the UAV's colour while offloading, light grey local,
                                  dark grey no task
  world/uav/<id>/plan             planned trajectory, 3-D line strip (static)
  world/uav/<id>/planned          planned position, one row per slot
  world/uav/<id>/setpoint         setpoints sent, one row per log_setpoint
  world/uav/<id>/flown            telemetry position, one row per log_flown
  world/uav/<id>/flown_trail/<k>  the flown path so far, in segments of up to 400 points
  world/links/<u>                 line user -> UAV: per slot from the plan
                                  (``planned_links=True``), or live from log_link,
                                  following the UAV's flown position while active
  metrics/objective               objective per outer iteration (timeline ``iteration``)
  metrics/delay_s                 planned total task delay per slot
  metrics/uav_energy_j            planned energy per slot, one series per UAV
  metrics/offloaded_bits          planned offloaded bits per slot
  metrics/tracking_error_m/<id>   from log_tracking_error
  metrics/queue/<id>              from log_queue
  metrics/<name>                  from log_metric (the planned names above are reserved)
  events                          from log_event
  plan/summary                    the plan's metrics as a markdown table (static)
  plan/objective_per_iteration    the objective history as a bar chart (static, any timeline)

Cost. The live methods append to Python lists (about a microsecond per call).
Rows go to rerun with ``send_columns``, one chunk per entity, in groups: each
UAV's streams, the links, each metric, the events. A group is sent when its
``flush_interval_s`` (1 s) of wall time is up, checked on each call (no thread),
or when a buffer reaches ``batch_rows``. The groups are staggered so that one
call never flushes the whole fleet. The file's content does not depend on the
flush schedule. The recorder is not thread-safe: call it from one thread (the
fly loop's event loop). ``tools/bench_viz.py`` measures the overhead, and
docs/visualisation.md has the numbers.
"""

from mecflight.viz.blueprint import make_blueprint
from mecflight.viz.buffers import NullRecorder
from mecflight.viz.recorder import Recorder, make_recorder, view_plan
from mecflight.viz.series import PlanSeries, plan_series
from mecflight.viz.sinks import DEFAULT_GRPC_PORT, DEFAULT_WEB_PORT, RecorderError, SinkSpec, parse_sink
from mecflight.viz.style import (ITERATION_TIMELINE, RESERVED_METRICS, TIMELINE, TRAIL_SEGMENT_POINTS, UAV_COLORS,
                                 USER_LOCAL_COLOR, uav_color)

__all__ = [
    "DEFAULT_GRPC_PORT",
    "DEFAULT_WEB_PORT",
    "ITERATION_TIMELINE",
    "RESERVED_METRICS",
    "TIMELINE",
    "TRAIL_SEGMENT_POINTS",
    "UAV_COLORS",
    "USER_LOCAL_COLOR",
    "NullRecorder",
    "PlanSeries",
    "Recorder",
    "RecorderError",
    "SinkSpec",
    "make_blueprint",
    "make_recorder",
    "parse_sink",
    "plan_series",
    "uav_color",
    "view_plan",
]
