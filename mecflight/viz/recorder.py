"""The recorder: buffers what a plan view or a flight logs and sends it to a rerun sink.

See :mod:`mecflight.viz` for the entities, sinks and costs. A :class:`Recorder`
starts nothing when it is built: :meth:`Recorder.open` (or ``with``) connects
the sink, spawning or serving a viewer if asked; :func:`make_recorder` returns
an opened one.
"""

from __future__ import annotations

import atexit
import math
import subprocess
import time
import uuid
import warnings
from typing import Any, Callable, Literal, Sequence
from urllib.parse import quote

import numpy as np

from planner.errors import InputError
from planner.plan import Plan

from mecflight.viz.blueprint import make_blueprint
from mecflight.viz.buffers import NullRecorder, Buffer, Group, take_points, buffer_times, UavGroup
from mecflight.viz.series import PlanSeries, plan_summary, plan_series
from mecflight.viz.sinks import (DEFAULT_GRPC_PORT, DEFAULT_WEB_PORT, RecorderError, SinkSpec, listening, no_display,
                                 pick_port, start_viewer_process, stop_viewer_process, parse_sink)
from mecflight.viz.style import (AREA_COLOR, ITERATION_TIMELINE, RESERVED_METRICS, TIMELINE, USER_IDLE_COLOR,
                                 USER_LOCAL_COLOR, dimmed, LOCAL_TASK, lightened, uav_color)
from mecflight.viz.tracks import extend_trail, log_replan

__all__ = ["NullRecorder", "Recorder", "make_recorder", "view_plan"]

_GOLDEN = 0.6180339887498949


class Recorder(NullRecorder):
    """Logs to a rerun recording stream; see the module docstring for entities and sinks.

    Build it with :func:`make_recorder`. Live rows are buffered per group (each UAV's streams,
    the links, each metric, the events) and a group goes out when its ``flush_interval_s`` of
    wall time is up or one of its buffers holds ``batch_rows`` rows; groups are staggered over
    the interval so no single call pays for all of them. ``clock`` (wall seconds) is
    injectable for tests.
    """

    enabled = True

    def __init__(self, sink: SinkSpec, *, layout: Literal["plan", "flight"] = "flight",
                 recording_name: str | None = None, batch_rows: int = 2048, flush_interval_s: float = 1.0,
                 announce: Callable[[str], None] | None = None, clock: Callable[[], float] = time.monotonic,
                 application_id: str = "mecflight") -> None:
        import rerun as rr

        self._rr = rr
        self.sink = sink
        self.url = None
        self._server: subprocess.Popen | None = None
        self._batch_rows = int(batch_rows)
        self._interval_s = float(flush_interval_s)
        self._clock = clock
        self._closed = False
        self.dropped: list[str] = []  # batches a live flush could not send (the flight goes on)
        self._n_groups = 0
        self._uav_groups: dict[int | str, UavGroup] = {}
        self._metrics: dict[str, Group] = {}  # one buffer each
        self._events = Group(0.0, {})
        self._event_rows: list[tuple[float, str, str]] = []
        self._links = Group(0.0, {})
        self._link_events: dict[int, list[tuple[float, int | str | None]]] = {}
        self._link_state: dict[int, int | str | None] = {}
        self._trail: dict[int | str, tuple[int, list[np.ndarray]]] = {}
        self._user_xyz: np.ndarray | None = None
        self._plan_pos: np.ndarray | None = None  # (n_uav, n_slot, 3)
        self._slot_s = 1.0
        self._layout = layout
        self._recording_name = recording_name
        self._announce = announce
        self._application_id = application_id
        self._rec: Any = None  # the RecordingStream, once open() has connected the sink

    @property
    def is_open(self) -> bool:
        return self._rec is not None

    def open(self) -> "Recorder":
        """Connect the sink: open the file, or spawn/serve a viewer. Nothing is started before this."""
        if self._rec is not None:
            return self
        rr, sink = self._rr, self.sink
        recording_name, announce, application_id = self._recording_name, self._announce, self._application_id
        blueprint = make_blueprint(self._layout)

        if sink.kind == "spawn" and not listening(DEFAULT_GRPC_PORT) and no_display():
            raise InputError("rerun", "spawn", "no display for the native viewer (DISPLAY and WAYLAND_DISPLAY "
                             "are unset); use --rerun serve or --rerun save:PATH.rrd")
        self._rec = rr.RecordingStream(application_id, recording_id=uuid.uuid4())
        if sink.kind == "save":
            assert sink.path is not None
            self._rec.save(sink.path, default_blueprint=blueprint)
            message = f"rerun: recording to {sink.path}"
        elif sink.kind == "spawn":
            if listening(DEFAULT_GRPC_PORT):
                message = f"rerun: streaming to the viewer already on 127.0.0.1:{DEFAULT_GRPC_PORT}"
            else:
                # Started detached, in its own session: the window is the user's to close.
                start_viewer_process("spawn", ["--bind", "127.0.0.1", "--port", str(DEFAULT_GRPC_PORT),
                                                "--expect-data-soon"], [DEFAULT_GRPC_PORT], settle_s=1.0)
                message = f"rerun: streaming to a new native viewer on 127.0.0.1:{DEFAULT_GRPC_PORT}"
            self._rec.connect_grpc(f"rerun+http://127.0.0.1:{DEFAULT_GRPC_PORT}/proxy", default_blueprint=blueprint)
        elif sink.kind == "serve":
            grpc_port = pick_port(DEFAULT_GRPC_PORT)
            web_port = pick_port(DEFAULT_WEB_PORT, avoid=grpc_port)
            self._server = start_viewer_process(
                "serve", ["--serve-web", "--bind", "127.0.0.1", "--port", str(grpc_port),
                          "--web-viewer-port", str(web_port)], [grpc_port, web_port], settle_s=0.2)
            atexit.register(stop_viewer_process, self._server)
            grpc_uri = f"rerun+http://127.0.0.1:{grpc_port}/proxy"
            self._rec.connect_grpc(grpc_uri, default_blueprint=blueprint)
            self.url = f"http://127.0.0.1:{web_port}/?url={quote(grpc_uri, safe='')}"
            message = f"rerun: web viewer at {self.url}"
        else:  # pragma: no cover - SinkSpec is validated by parse_sink
            raise ValueError(f"unknown sink {sink!r}")
        if recording_name:
            self._rec.send_recording_name(recording_name)
        self._rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        if announce is not None:
            announce(message)
        return self

    def __enter__(self) -> "Recorder":
        return self.open()

    # ---------------------------------------------------------------- plan

    def log_plan(self, plan: Plan, *, planned_links: bool = True) -> None:
        """Log the area, users, planned trajectories, per-slot metrics and the objective history.

        ``planned_links=True`` (plan view) draws ``world/links/<u>`` and colours users per slot
        from the offload plan; a flight passes False so :meth:`log_link` owns those entities.
        """
        self._require_open()
        rr = self._rr
        rec = self._rec
        sc = plan.scenario
        series = plan_series(plan)
        n_uav, n_slot = series.pos_xyz_m.shape[:2]
        n_user = series.user_xyz_m.shape[0]
        self._user_xyz = series.user_xyz_m
        self._plan_pos = series.pos_xyz_m
        self._slot_s = sc.time.slot_s
        slot_time = [rr.TimeColumn(TIMELINE, duration=series.t_s)]

        lx, ly = sc.area.size_x_m, sc.area.size_y_m
        outline = np.array([[0, 0, 0], [lx, 0, 0], [lx, ly, 0], [0, ly, 0], [0, 0, 0]], dtype=float)
        rec.log("world/area", rr.LineStrips3D([outline], colors=[AREA_COLOR], radii=rr.Radius.ui_points(1.0),
                                              labels=[f"area {lx:g} × {ly:g} m"], show_labels=False), static=True)

        for u in range(n_user):
            rec.log(f"world/users/{u}", rr.Points3D.from_fields(
                positions=series.user_xyz_m[u:u + 1], radii=rr.Radius.ui_points(6.0), labels=[f"user {u}"]),
                static=True)
        if planned_links:
            self._log_planned_links(series, slot_time)
        else:
            for u in range(n_user):
                rec.send_columns(f"world/users/{u}", [rr.TimeColumn(TIMELINE, duration=np.zeros(1))],
                                 rr.Points3D.columns(colors=[USER_LOCAL_COLOR]))

        for m in range(n_uav):
            color = uav_color(m)
            rec.log(f"world/uav/{m}/plan", rr.LineStrips3D(
                [series.pos_xyz_m[m]], colors=[dimmed(color)], radii=rr.Radius.ui_points(1.5),
                labels=[f"UAV {m} plan"], show_labels=False), static=True)
            rec.log(f"world/uav/{m}/planned", rr.Points3D.from_fields(
                colors=[dimmed(color)], radii=rr.Radius.ui_points(5.0)), static=True)
            rec.send_columns(f"world/uav/{m}/planned", slot_time,
                             rr.Points3D.columns(positions=series.pos_xyz_m[m]))

        history = plan.history.get("objective") if isinstance(plan.history, dict) else None
        if history:
            try:
                values = np.asarray(history, dtype=float)
            except (TypeError, ValueError):
                raise InputError("plan", "history.objective", "expected a list of numbers") from None
            if values.ndim != 1 or not np.isfinite(values).all():
                raise InputError("plan", "history.objective", "expected a list of finite numbers")
            rec.log("metrics/objective", rr.SeriesLines(names=["objective"], colors=[(230, 230, 230)]), static=True)
            rec.send_columns("metrics/objective",
                             [rr.TimeColumn(ITERATION_TIMELINE, sequence=np.arange(len(values)))],
                             rr.Scalars.columns(scalars=values))
            # the same history, timeline-free, so the convergence shows whatever timeline is selected
            rec.log("plan/objective_per_iteration", rr.BarChart(values, color=(230, 230, 230)), static=True)

        white = [(230, 230, 230)]
        rec.log("metrics/delay_s", rr.SeriesLines(names=["planned delay per slot [s]"], colors=white), static=True)
        rec.send_columns("metrics/delay_s", slot_time, rr.Scalars.columns(scalars=series.delay_s))
        rec.log("metrics/uav_energy_j", rr.SeriesLines(names=[f"UAV {m}" for m in range(n_uav)],
                                                       colors=[uav_color(m) for m in range(n_uav)]), static=True)
        rec.send_columns("metrics/uav_energy_j", slot_time,
                         rr.Scalars.columns(scalars=series.uav_energy_j.ravel()).partition(np.full(n_slot, n_uav)))
        rec.log("metrics/offloaded_bits", rr.SeriesLines(names=["planned offloaded bits per slot"], colors=white),
                static=True)
        rec.send_columns("metrics/offloaded_bits", slot_time, rr.Scalars.columns(scalars=series.offloaded_bits))
        rec.log("plan/summary", rr.TextDocument(plan_summary(plan), media_type=rr.MediaType.MARKDOWN), static=True)

    def _log_planned_links(self, series: PlanSeries, slot_time: list[Any]) -> None:
        """Per user, one row per slot: a line to the serving UAV's planned position, or none."""
        rr, rec = self._rr, self._rec
        n_slot, n_user = series.serving.shape
        for u in range(n_user):
            serving = series.serving[:, u]
            colors = [uav_color(int(m)) if m >= 0 else (USER_LOCAL_COLOR if m == LOCAL_TASK else USER_IDLE_COLOR)
                      for m in serving]
            rec.send_columns(f"world/users/{u}", slot_time, rr.Points3D.columns(colors=colors))
            slots = np.flatnonzero(serving >= 0)
            strips = [np.stack([series.user_xyz_m[u], series.pos_xyz_m[serving[n], n]]) for n in slots]
            columns = rr.LineStrips3D.columns(strips=strips, colors=[uav_color(int(serving[n])) for n in slots],
                                              radii=np.full(len(strips), -1.5, dtype=np.float32))
            rec.send_columns(f"world/links/{u}", slot_time, columns.partition((serving >= 0).astype(np.int64)))

    # ---------------------------------------------------------------- live

    def _next_due(self) -> float:
        """First due time of a new group: golden-ratio offsets spread groups over the interval."""
        self._n_groups += 1
        return self._clock() + self._interval_s * ((self._n_groups * _GOLDEN) % 1.0)

    def _uav(self, uav_id: int | str) -> UavGroup:
        """A UAV's group, created (with the static styling of its entities) on first use."""
        group = self._uav_groups.get(uav_id)
        if group is not None:
            return group
        group = self._uav_groups[uav_id] = UavGroup(uav_id, self._next_due())
        rr, rec = self._rr, self._rec
        color = uav_color(uav_id)
        rec.log(group.flown.path, rr.Points3D.from_fields(
            colors=[color], radii=rr.Radius.ui_points(8.0), labels=[f"UAV {uav_id}"], show_labels=True), static=True)
        rec.log(group.setpoint.path, rr.Points3D.from_fields(colors=[lightened(color)], radii=rr.Radius.ui_points(4.0)),
                static=True)
        rec.log(group.tracking.path, rr.SeriesLines(colors=[color], names=[f"UAV {uav_id}"]), static=True)
        rec.log(group.queue.path, rr.SeriesLines(colors=[color], names=[f"UAV {uav_id}"]), static=True)
        return group

    def _flush_when_due(self, group: Group | UavGroup, buf: Buffer, flush: Callable[..., None]) -> None:
        """Send ``group``'s rows once its batch interval is up or ``buf`` holds a batch."""
        if self._clock() >= group.due or len(buf.t) >= self._batch_rows:
            self._live(flush, group)

    def log_setpoint(self, uav_id: int | str, t_s: float, pos_xyz_m: Sequence[float]) -> None:
        """One setpoint sent to UAV ``uav_id`` at mission time ``t_s``; position (x, y, z) in the area frame."""
        group = self._uav(uav_id)
        buf = group.setpoint
        buf.t.append(t_s)
        buf.v.extend(pos_xyz_m)  # copies: the caller may reuse its array
        self._flush_when_due(group, buf, self._flush_uav)

    def log_setpoint_track(self, uav_id: int | str, t_s: np.ndarray, pos_xyz_m: np.ndarray) -> None:
        """A whole precomputed setpoint stream at once: t_s (K,), pos_xyz_m (K, 3)."""
        t = np.asarray(t_s, dtype=float)
        pos = np.asarray(pos_xyz_m, dtype=float)
        if t.ndim != 1 or pos.shape != (t.size, 3):
            raise ValueError(f"log_setpoint_track: t_s (K,) and pos_xyz_m (K, 3), got {t.shape} and {pos.shape}")
        group = self._uav(uav_id)
        self._rec.send_columns(group.setpoint.path, [self._rr.TimeColumn(TIMELINE, duration=t)],
                               self._rr.Points3D.columns(positions=pos))

    def log_air_track(self, uav_id: int | str, t_s: np.ndarray, true_xyz_m: np.ndarray, wind_xyz_m_s: np.ndarray) -> None:
        """A weather flight's truth, after it: the SITL's *true* positions ``world/uav/<id>/true`` beside the
        reported ``flown`` ones, and the wind there as arrows ``world/uav/<id>/wind`` (10 s of the air's travel);
        t_s (K,), true_xyz_m and wind_xyz_m_s (K, 3) in the area frame (x east, y north, z up)."""
        t = np.asarray(t_s, dtype=float)
        pos, wind = np.asarray(true_xyz_m, dtype=float), np.asarray(wind_xyz_m_s, dtype=float)
        if t.ndim != 1 or pos.shape != (t.size, 3) or wind.shape != (t.size, 3):
            raise ValueError(f"log_air_track: t_s (K,), positions and winds (K, 3), got {t.shape}, {pos.shape}, "
                             f"{wind.shape}")
        self._require_open()
        rr, rec = self._rr, self._rec
        color = uav_color(uav_id)
        rec.log(f"world/uav/{uav_id}/true", rr.Points3D.from_fields(colors=[lightened(color)],
                                                                     radii=rr.Radius.ui_points(5.0)), static=True)
        rec.log(f"world/uav/{uav_id}/wind", rr.Arrows3D.from_fields(colors=[color]), static=True)
        time = [rr.TimeColumn(TIMELINE, duration=t)]
        rec.send_columns(f"world/uav/{uav_id}/true", time, rr.Points3D.columns(positions=pos))
        rec.send_columns(f"world/uav/{uav_id}/wind", time, rr.Arrows3D.columns(origins=pos, vectors=10.0 * wind))

    def log_flown(self, uav_id: int | str, t_s: float, pos_xyz_m: Sequence[float]) -> None:
        """The telemetry position of UAV ``uav_id`` at mission time ``t_s``, (x, y, z) in the area frame."""
        group = self._uav(uav_id)
        buf = group.flown
        buf.t.append(t_s)
        buf.v.extend(pos_xyz_m)
        self._flush_when_due(group, buf, self._flush_uav)

    def log_tracking_error(self, uav_id: int | str, t_s: float, err_m: float) -> None:
        """Distance between setpoint and flown position, ``metrics/tracking_error_m/<id>``."""
        group = self._uav(uav_id)
        buf = group.tracking
        buf.t.append(t_s)
        buf.v.append(err_m)
        self._flush_when_due(group, buf, self._flush_uav)

    def log_queue(self, uav_id: int | str, t_s: float, length: float) -> None:
        """Tasks queued or running on UAV ``uav_id``'s edge server, ``metrics/queue/<id>``."""
        group = self._uav(uav_id)
        buf = group.queue
        buf.t.append(t_s)
        buf.v.append(length)
        self._flush_when_due(group, buf, self._flush_uav)

    def log_metric(self, name: str, t_s: float, value: float) -> None:
        """A scalar ``metrics/<name>``; ``name`` may contain ``/`` to group series."""
        group = self._metrics.get(name)
        if group is None:
            clean = name.strip("/")
            head = clean.split("/")[0]
            if not clean or head in RESERVED_METRICS or head in ("tracking_error_m", "queue"):
                raise ValueError(f"metric name {name!r} is empty or reserved for the planned/per-UAV series")
            group = self._metrics[name] = Group(self._next_due(), {"v": Buffer(f"metrics/{clean}")})
        buf = group.buffers["v"]
        buf.t.append(t_s)
        buf.v.append(value)
        self._flush_when_due(group, buf, self._flush_scalars)

    def log_event(self, t_s: float, text: str, level: str = "INFO") -> None:
        """A line in the ``events`` text log (mode changes, failsafes, reroutes)."""
        self._event_rows.append((t_s, str(text), str(level)))
        if self._clock() >= self._events.due or len(self._event_rows) >= self._batch_rows:
            self._live(self._flush_events)

    def log_link(self, user: int, uav_id: int | str | None, t_s: float) -> None:
        """User ``user`` starts uploading to ``uav_id`` at ``t_s``; ``None`` ends its upload."""
        if self._user_xyz is None:
            raise ValueError("log_link needs the user positions: call log_plan(plan) first")
        if not 0 <= int(user) < self._user_xyz.shape[0]:
            raise ValueError(f"log_link: user {user} is not in [0, {self._user_xyz.shape[0]})")
        if uav_id is not None:
            self._uav(uav_id)
        if not self._link_events and not any(m is not None for m in self._link_state.values()):
            self._links.due = self._clock() + self._interval_s * 0.5  # out of phase with the UAV groups
        self._link_events.setdefault(int(user), []).append((t_s, uav_id))
        if self._clock() >= self._links.due:
            self._live(self._flush_links)

    # ---------------------------------------------------------------- flushing

    def _live(self, flush: Callable[..., None], *args: Any) -> None:
        """A flush triggered by a live call: never let a bad sample abort the caller (a flight).

        The batch is dropped, the first failure warned about, and :meth:`close` reports them all.
        """
        try:
            flush(*args)
        except Exception as exc:  # noqa: BLE001 - visualisation must not take a flight down
            if not self.dropped:
                warnings.warn(f"rerun recorder dropped a batch: {exc}", RuntimeWarning, stacklevel=3)
            self.dropped.append(str(exc))

    def flush(self) -> None:
        """Send every buffered row to rerun now (non-blocking; :meth:`close` waits for the sink)."""
        self._require_open()
        for group in list(self._uav_groups.values()):
            self._flush_uav(group, links=False)
        self._flush_links()
        for group in self._metrics.values():
            self._flush_scalars(group)
        self._flush_events()

    def _links_busy(self) -> bool:
        return bool(self._link_events) or any(m is not None for m in self._link_state.values())

    def _flush_uav(self, group: UavGroup, *, links: bool = True) -> None:
        rr, rec = self._rr, self._rec
        now = self._clock()
        group.due = now + self._interval_s
        time_col = rr.TimeColumn
        track = None
        for buf, is_flown in ((group.setpoint, False), (group.flown, True)):
            if buf.t:
                t, pos = take_points(buf)
                rec.send_columns(buf.path, [time_col(TIMELINE, duration=t)], rr.Points3D.columns(positions=pos))
                order = np.argsort(t, kind="stable")
                if is_flown or track is None:
                    track = (t[order], pos[order])
                if is_flown:
                    self._extend_trail(group.uav_id, *track)
        if track is not None and self._links_busy():
            group.recent.append(track)
        elif track is not None:
            group.recent, group.before = [], track[1][-1]
        for buf in (group.tracking, group.queue):
            if buf.t:
                t = buffer_times(buf)
                v = np.asarray(buf.v, dtype=float)
                buf.t.clear()
                buf.v.clear()
                rec.send_columns(buf.path, [time_col(TIMELINE, duration=t)], rr.Scalars.columns(scalars=v))
        if links and self._links_busy() and now >= self._links.due:
            self._flush_links()

    def _flush_scalars(self, group: Group) -> None:
        group.due = self._clock() + self._interval_s
        buf = group.buffers["v"]
        if buf.t:
            t = buffer_times(buf)
            v = np.asarray(buf.v, dtype=float)
            buf.t.clear()
            buf.v.clear()
            self._rec.send_columns(buf.path, [self._rr.TimeColumn(TIMELINE, duration=t)],
                                   self._rr.Scalars.columns(scalars=v))

    def _flush_events(self) -> None:
        self._events.due = self._clock() + self._interval_s
        if self._event_rows:
            rows, self._event_rows = self._event_rows, []
            self._rec.send_columns("events", [self._rr.TimeColumn(TIMELINE, duration=np.array([r[0] for r in rows]))],
                                   self._rr.TextLog.columns(text=[r[1] for r in rows], level=[r[2] for r in rows]))

    def _track(self, group: UavGroup) -> tuple[np.ndarray, np.ndarray] | None:
        """The UAV's positions since the last links flush: flushed ones and those still buffered."""
        parts = list(group.recent)
        for buf in (group.flown, group.setpoint):
            if buf.t:
                t = np.asarray(buf.t, dtype=float)
                pos = np.asarray(buf.v, dtype=float)
                if pos.size == 3 * t.size:
                    parts.append((t, pos.reshape(-1, 3)))
                break
        if not parts:
            return None
        t = np.concatenate([p[0] for p in parts])
        pos = np.concatenate([p[1] for p in parts])
        order = np.argsort(t, kind="stable")
        return t[order], pos[order]

    def _uav_position(self, uav_id: int | str, t_s: float,
                      track: tuple[np.ndarray, np.ndarray] | None) -> np.ndarray | None:
        """Where UAV ``uav_id`` was at ``t_s``: the sample at or before it, the position before the
        window, the window's first, or the planned slot position; None if nothing is known."""
        if track is not None:
            t, pos = track
            i = int(np.searchsorted(t, t_s, side="right")) - 1
            if i >= 0:
                return pos[i]
        group = self._uav_groups.get(uav_id)
        if group is not None and group.before is not None:
            return group.before
        if track is not None:
            return track[1][0]
        if self._plan_pos is not None and isinstance(uav_id, (int, np.integer)) and 0 <= uav_id < self._plan_pos.shape[0]:
            n = int(np.clip(math.floor(t_s / self._slot_s), 0, self._plan_pos.shape[1] - 1))
            return self._plan_pos[uav_id, n]
        return None

    def _flush_links(self) -> None:
        """Rows of world/links/<u>: one at each link event, and one at each sample of the linked
        UAV while the link is up, so the line follows the UAV; users recoloured at events."""
        self._links.due = self._clock() + self._interval_s
        if not self._links_busy():
            return
        rr, rec = self._rr, self._rec
        assert self._user_xyz is not None
        tracks = {m: self._track(g) for m, g in self._uav_groups.items()}
        events_by_user, self._link_events = self._link_events, {}
        users = set(events_by_user) | {u for u, m in self._link_state.items() if m is not None}
        for u in sorted(users):
            events = sorted(events_by_user.get(u, []), key=lambda e: e[0])
            spans = [(-math.inf, self._link_state.get(u))] + events
            rows: list[tuple[float, Any]] = []  # (t, uav or None)
            for i, (start, m) in enumerate(spans):
                end = spans[i + 1][0] if i + 1 < len(spans) else math.inf
                if i > 0:
                    rows.append((start, m))
                track = tracks.get(m) if m is not None else None
                if track is not None:
                    t = track[0]
                    lo = max(start, self._uav_groups[m].linked_to_s)
                    rows.extend((float(ts), m) for ts in t[(t > lo) & (t < end)])
            if events:
                self._link_state[u] = events[-1][1]
            if not rows:
                continue
            rows.sort(key=lambda r: r[0])
            strips, colors, lengths = [], [], []
            for ts, m in rows:
                end_xyz = None if m is None else self._uav_position(m, ts, tracks.get(m))
                if end_xyz is None:
                    lengths.append(0)
                else:
                    strips.append(np.stack([self._user_xyz[u], end_xyz]))
                    colors.append(uav_color(m))
                    lengths.append(1)
            time_col = [rr.TimeColumn(TIMELINE, duration=np.array([r[0] for r in rows], dtype=float))]
            columns = rr.LineStrips3D.columns(strips=strips, colors=colors,
                                              radii=np.full(len(strips), -1.5, dtype=np.float32))
            rec.send_columns(f"world/links/{u}", time_col, columns.partition(lengths))
            if events:
                ev_colors = [uav_color(m) if m is not None else USER_LOCAL_COLOR for _, m in events]
                rec.send_columns(f"world/users/{u}", [rr.TimeColumn(
                    TIMELINE, duration=np.array([e[0] for e in events], dtype=float))],
                    rr.Points3D.columns(colors=ev_colors))
        for m, group in self._uav_groups.items():
            track = tracks[m]
            if track is not None:
                group.linked_to_s = max(group.linked_to_s, float(track[0][-1]))
                if group.recent:
                    group.before = group.recent[-1][1][-1]
            group.recent = []

    def _extend_trail(self, uav_id: int | str, t: np.ndarray, pos: np.ndarray) -> None:
        extend_trail(self._rr, self._rec, self._trail, uav_id, t, pos)

    def log_replan(self, effect_s: float, version: int, trigger: str, old_pos_m: np.ndarray, new_pos_m: np.ndarray,
                   first_slot: int, altitude_m: float, **values: Any) -> None:
        """An accepted replan (:func:`mecflight.viz.tracks.log_replan`: new and superseded paths, a text line,
        the predicted ρ before/after as ``values``)."""
        self._require_open()
        log_replan(self._rr, self._rec, effect_s, version, trigger, old_pos_m, new_pos_m, first_slot, altitude_m,
                   **values)

    # ---------------------------------------------------------------- lifetime

    def wait(self) -> None:
        """Block until Ctrl-C (serve: the web viewer stays reachable meanwhile); no-op for other sinks."""
        self._require_open()
        self.flush()
        self._rec.flush(timeout_sec=10.0)
        if self._server is not None:
            try:
                self._server.wait()
            except KeyboardInterrupt:
                pass

    def _require_open(self) -> None:
        if self._rec is None:
            raise RecorderError(f"rerun {self.sink}: the recorder is not open (call open() or use `with`)")

    def close(self) -> None:
        """Flush everything, wait for the sink to take it, finish the file or stop the server."""
        if self._closed:
            return
        self._closed = True
        if self._rec is None:
            return  # never opened: nothing was started, nothing to finish
        try:
            self.flush()
            self._rec.flush(timeout_sec=30.0)
        except RuntimeError as exc:
            raise RecorderError(f"rerun {self.sink}: {str(exc).splitlines()[0]}") from None
        else:
            if self.dropped:
                raise RecorderError(f"rerun {self.sink}: {len(self.dropped)} batch(es) dropped; "
                                    f"first: {self.dropped[0]}")
        finally:
            self._rec.disconnect()
            if self._server is not None:
                stop_viewer_process(self._server)


def make_recorder(sink: str | SinkSpec | None, *, layout: Literal["plan", "flight"] = "flight",
                  recording_name: str | None = None, announce: Callable[[str], None] | None = None,
                  **options: Any) -> NullRecorder:
    """A :class:`Recorder` for ``sink`` (``"spawn"``, ``"serve"``, ``"save:PATH.rrd"``), or a NullRecorder for None.

    ``announce`` receives one line saying where the recording goes (the URL for serve).
    Bad specs and unavailable viewers raise :class:`InputError` before anything is logged.
    """
    if sink is None:
        return NullRecorder()
    spec = sink if isinstance(sink, SinkSpec) else parse_sink(sink)
    return Recorder(spec, layout=layout, recording_name=recording_name, announce=announce, **options).open()


def view_plan(plan: Plan, sink: str | SinkSpec, *, announce: Callable[[str], None] | None = None) -> NullRecorder:
    """Log ``plan`` with the plan layout and return the open recorder (the caller waits/closes)."""
    name = f"{plan.method} plan, seed {plan.instance.seed}"
    rec = make_recorder(sink, layout="plan", recording_name=name, announce=announce)
    try:
        rec.log_plan(plan, planned_links=True)
        rec.flush()
    except BaseException:
        rec.close()
        raise
    return rec


# --------------------------------------------------------------------------- reading back
