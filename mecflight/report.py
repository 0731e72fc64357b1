"""The flight report (docs/design.md §11.3): typed, frozen, and serialised to ``report.json`` (``mecflight.flight/1``).

:class:`FlightReport` is the document; :meth:`FlightReport.to_json` gives the JSON object (keys in the
documented order, absent blocks left out) and :meth:`FlightReport.from_json` reads one back, so
``FlightReport.from_json(d).to_json() == d``. :mod:`mecflight.reporting` makes it from a flight's
:class:`~mecflight.bridge.flight.FlightResult` (the analysis); this module is only the schema. ``jobs`` counts the tasks' terminal states and
``realized`` puts the flown mission's delay, UAV energy (compute + flown), offloaded bits, deadline misses and
their ρ with the plan's weights (``objective``) next to ``planned``. Per UAV (:class:`UavReport`):

``tracking_rms_m`` / ``tracking_max_m``  horizontal distance between the flown
    position (LOCAL_POSITION_NED, mapped to the area frame through the
    vehicle's measured home) and the plan's position at every slot boundary
    n = 0 … N−1. Flown positions are interpolated (cubic Hermite with the
    reported velocity) at the slot times; the vehicle's time_boot_ms is mapped
    onto the mission clock by a linear fit against arrival times, shifted to
    the fastest arrivals (the latency floor).
``planned_energy_j``  the plan's propulsion energy of this UAV, Σ_n P(‖v_n‖)·dt
    (as the planner's ``flight_energy_j`` counts it);
``flown_energy_j``  battery energy (BATTERY_STATUS.energy_consumed) used over the
    same horizon T from slot 0; ``flown_energy_total_j`` the whole flight;
``setpoint_rate_hz``  achieved timeline setpoint rate in mission Hz;
``setpoint_jitter_p99_ms``  99th percentile of |interval − nominal| between
    consecutive timeline setpoint sends, in wall-clock ms (mission ms in virtual time);
``landed``  the end action finished with the vehicle on the ground;
``lost``  its HEARTBEAT stopped for ``give_up_s`` during the mission (the
    dispatcher re-routed its work; the end action was commanded best effort);
``link_gaps``  every outage the bridge declared (:class:`LinkGapReport`, HEARTBEAT older than
    ``link_loss_s``): ``start_s``/``end_s`` the vehicle's silence (last message
    before, first after), ``duration_s``, ``heartbeat_gap_s``, ``detected_s``,
    ``mode_on_return`` (e.g. ``AUTO.LOITER`` after the autopilot's own
    offboard-loss failsafe), ``resumed``/``resumed_s`` (OFFBOARD/GUIDED taken
    back), ``gave_up``; ``resumes`` counts the re-entries.

Times in ``link_gaps`` and in ``--link-faults blackout=START+DURATION`` are
*mission time*: seconds from slot 0 of the plan (the dispatcher's and the
recording's zero); before slot 0 (take-off, transit) mission time is negative.

``link`` (:class:`LinkReport`, with link faults): the faults injected, the policy's timeouts and each fault
proxy's counts per direction (``up`` vehicle → bridge, ``down`` bridge → vehicle): forwarded, dropped, duplicated.

``mission`` (:class:`~mecflight.mission_report.MissionReport`, with ``fly --mode mission``): uploads, per-slot
lateness against the plan and the objective against an offboard flight (fields in :mod:`mecflight.mission_report`).

``world`` (:class:`WorldReport`, with ``--world``, made by :meth:`mecflight.world.World.record`): the file, the tasks' knowledge and seed, the true tasks against
the forecast (``tasks``: ``true``, ``foreseen``, ``unforeseen`` and ``forecast_only`` planned tasks that never
came), the channel as sampled, and the faults applied (``uav_loss`` with ``silenced_s``, the mission time the
vehicle went silent, None if the flight ended first; ``blackouts``).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, fields
from functools import cached_property
from pathlib import Path
from typing import Any, Mapping

from mecflight.bridge.flight import FlightResult
from mecflight.mission_report import MissionReport


__all__ = ["REPORT_SCHEMA", "ClockReport", "EventRecord", "FlightReport", "FlyReport", "JobsSummary", "LinkGapReport",
           "LinkReport", "ProxyCounts", "Realized", "SetpointsReport", "SpeedCheckReport", "UavReport", "WeatherReport", "WorldReport",
           "planned_vs_realized"]

REPORT_SCHEMA = "mecflight.flight/1"


class _Record:
    """Flat records: ``to_json`` is the fields in order; ``from_json`` the inverse (nested records override)."""

    def to_json(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}  # type: ignore[arg-type]

    @classmethod
    def from_json(cls, d: Mapping[str, Any]):
        return cls(**{f.name: d[f.name] for f in fields(cls)})  # type: ignore[arg-type]


@dataclass(frozen=True)
class LinkGapReport(_Record):
    """One outage, mission seconds from slot 0 (see the module docstring)."""

    start_s: float | None
    end_s: float | None
    duration_s: float | None
    heartbeat_gap_s: float | None
    detected_s: float | None
    mode_on_return: str | None
    resumed: bool
    resumed_s: float | None
    gave_up: bool


@dataclass(frozen=True)
class EventRecord(_Record):
    """A step of the sequence at mission-clock time ``t_s``."""

    t_s: float | None
    event: str


@dataclass(frozen=True)
class UavReport:
    """One vehicle's entry of ``uavs`` (fields in report order)."""

    id: int
    name: str
    url: str | None
    autopilot: str | None  # "px4" / "ardupilot"
    sysid: int | None
    home_area_m: tuple[float, float, float] | None
    clock_rate: float | None
    tracking_rms_m: float | None
    tracking_max_m: float | None
    slots_tracked: int
    planned_energy_j: float | None
    flown_energy_j: float | None
    flown_energy_total_j: float | None
    setpoint_rate_hz: float | None
    setpoint_jitter_p99_ms: float | None
    setpoint_jitter_p50_ms: float | None
    setpoints_sent: int
    timeline_setpoints: int
    prime_setpoints: int
    landed: bool
    lost: bool
    left_offboard: str | None
    link_gaps: tuple[LinkGapReport, ...]
    resumes: int
    error: str | None
    tlog: str
    events: tuple[EventRecord, ...]

    def to_json(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["home_area_m"] = None if self.home_area_m is None else list(self.home_area_m)
        d["link_gaps"] = [g.to_json() for g in self.link_gaps]
        d["events"] = [e.to_json() for e in self.events]
        return d

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> "UavReport":
        values = {f.name: d[f.name] for f in fields(cls)}
        values["home_area_m"] = None if d["home_area_m"] is None else tuple(d["home_area_m"])
        values["link_gaps"] = tuple(LinkGapReport.from_json(g) for g in d["link_gaps"])
        values["events"] = tuple(EventRecord.from_json(e) for e in d["events"])
        return cls(**values)


@dataclass(frozen=True)
class SpeedCheckReport(_Record):
    ok: bool
    min_m_s: float | None
    max_m_s: float | None
    low_m_s: float
    high_m_s: float
    detail: str


@dataclass(frozen=True)
class SetpointsReport:
    """The flown timeline: rate, samples, its mission window and the in-mission speed check."""

    rate_hz: float
    samples: int
    duration_s: float | None
    mission_start_s: float | None
    mission_end_s: float | None
    takeoff_alt_m: float
    speed_check: SpeedCheckReport

    def to_json(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["speed_check"] = self.speed_check.to_json()
        return d

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> "SetpointsReport":
        values = {f.name: d[f.name] for f in fields(cls)}
        values["speed_check"] = SpeedCheckReport.from_json(d["speed_check"])
        return cls(**values)


@dataclass(frozen=True)
class JobsSummary(_Record):
    """Tasks by terminal state (``lost``: never finished; 0 in a complete run)."""

    total: int
    done_local: int
    done_uav: int
    missed_deadline: int
    rerouted: int
    lost: int


@dataclass(frozen=True)
class Realized(_Record):
    """What the flown mission achieved, the plan's metrics' counterparts (``uav_energy_j`` = compute + flown).

    ``uav_energy_j`` and ``objective`` (ρ with the plan's weights, E20) are None when no flown energy is known.
    """

    delay_s: float
    compute_energy_j: float
    uav_energy_j: float | None
    offloaded_bits: float
    deadline_misses: int
    objective: float | None


@dataclass(frozen=True)
class DatagramCounts(_Record):
    sent: int
    delivered: int
    no_endpoint: int
    unheard_frames: int = 0  # telemetry frames not built: nobody held their address (reports before it: 0)

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> "DatagramCounts":
        return cls(d["sent"], d["delivered"], d["no_endpoint"], d.get("unheard_frames", 0))


@dataclass(frozen=True)
class ClockReport:
    """The ``clock`` block; ``jumps`` and ``datagrams`` only in virtual time."""

    kind: str  # "virtual" / "wall"
    setpoint_timing: str  # "mission" / "wall": the clock setpoint rate and jitter are measured on
    unix_epoch_us: int  # mission time 0 in the tlogs' Unix stamps
    mission_s: float
    wall_s: float
    jumps: int | None = None
    datagrams: DatagramCounts | None = None

    def to_json(self) -> dict[str, Any]:
        d: dict[str, Any] = {"kind": self.kind, "setpoint_timing": self.setpoint_timing,
                             "unix_epoch_us": self.unix_epoch_us, "mission_s": self.mission_s, "wall_s": self.wall_s}
        if self.kind == "virtual":  # written even when the loop had none to count (null)
            d["jumps"] = self.jumps
        if self.datagrams is not None:
            d["datagrams"] = self.datagrams.to_json()
        return d

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> "ClockReport":
        return cls(d["kind"], d["setpoint_timing"], d["unix_epoch_us"], d["mission_s"], d["wall_s"], d.get("jumps"),
                   DatagramCounts.from_json(d["datagrams"]) if "datagrams" in d else None)


@dataclass(frozen=True)
class ProxyCounts(_Record):
    """One fault proxy's datagrams per direction (``up``/``down``)."""

    uav: int
    forwarded: Mapping[str, int]
    dropped: Mapping[str, int]
    duplicated: Mapping[str, int]


@dataclass(frozen=True)
class LinkReport:
    """The ``link`` block: the faults as given (``LinkFaults`` fields), the policy's timeouts, the proxies' counts."""

    faults: Mapping[str, Any]
    time: str
    link_loss_s: float
    give_up_s: float
    proxies: tuple[ProxyCounts, ...]

    def to_json(self) -> dict[str, Any]:
        return {"faults": dict(self.faults), "time": self.time, "link_loss_s": self.link_loss_s,
                "give_up_s": self.give_up_s, "proxies": [p.to_json() for p in self.proxies]}

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> "LinkReport":
        return cls(d["faults"], d["time"], d["link_loss_s"], d["give_up_s"],
                   tuple(ProxyCounts.from_json(p) for p in d["proxies"]))


@dataclass(frozen=True)
class WorldReport(_Record):
    """The ``world`` block (see the module docstring); times in mission seconds from slot 0."""

    file: str
    knowledge: str
    seed: int
    tasks: Mapping[str, int]
    channel: Mapping[str, Any]
    uav_loss: list[dict[str, Any]]
    blackouts: list[dict[str, Any]]


@dataclass(frozen=True)
class WeatherReport(_Record):
    """The ``weather`` block (a world with wind, turbulence, gusts or GPS error; :func:`mecflight.tracking.air_record`):
    per UAV the true and estimated tracking at slot boundaries, the wind met, planned against flown energy."""

    uavs: list[dict[str, Any]]


@dataclass(frozen=True)
class FlightReport:
    """``report.json``. ``planned`` is the plan's ``metrics`` (docs/design.md §11.2) as the plan writes them.

    ``clock`` None, ``link`` None and ``dispatch_events`` None are left out of the JSON; ``jobs`` and
    ``realized`` None are written as null (no task was dispatched).
    """

    method: str
    seed: int
    backend: str
    speedup: float | str  # "max" in virtual time
    end_action: str
    uavs: tuple[UavReport, ...]
    planned: Mapping[str, Any]
    setpoints: SetpointsReport | None
    error: str | None
    interrupted: bool
    clock: ClockReport | None = None
    jobs: JobsSummary | None = None
    realized: Realized | None = None
    link: LinkReport | None = None
    dispatch_events: tuple[str, ...] | None = None
    world: WorldReport | None = None
    weather: WeatherReport | None = None
    mission: MissionReport | None = None  # fly --mode mission (mecflight.mission_report)
    schema: str = REPORT_SCHEMA
    control: Mapping[str, Any] | None = None  # mecflight.control.control_record: mode, replans, step wall times
    resume: Mapping[str, Any] | None = None  # fly --resume: the gap without a controller (mecflight.resume.gap_record)

    @property
    def ok(self) -> bool:
        """Flown to the end: no failed step, not interrupted, every UAV landed and none lost."""
        return self.error is None and not self.interrupted and all(u.landed and not u.lost for u in self.uavs)

    def to_json(self) -> dict[str, Any]:
        d: dict[str, Any] = {"schema": self.schema, "method": self.method, "seed": self.seed, "backend": self.backend,
                             "speedup": self.speedup, "end_action": self.end_action,
                             "uavs": [u.to_json() for u in self.uavs], "planned": dict(self.planned),
                             "setpoints": None if self.setpoints is None else self.setpoints.to_json(),
                             "error": self.error, "interrupted": self.interrupted}
        if self.clock is not None:
            d["clock"] = self.clock.to_json()
        d["jobs"] = None if self.jobs is None else self.jobs.to_json()
        d["realized"] = None if self.realized is None else self.realized.to_json()
        if self.link is not None:
            d["link"] = self.link.to_json()
        if self.dispatch_events is not None:
            d["dispatch_events"] = list(self.dispatch_events)
        if self.world is not None:
            d["world"] = self.world.to_json()
        if self.weather is not None:
            d["weather"] = self.weather.to_json()
        if self.control is not None:
            d["control"] = dict(self.control)
        if self.mission is not None:
            d["mission"] = self.mission.to_json()
        if self.resume is not None:
            d["resume"] = dict(self.resume)
        return d

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> "FlightReport":
        return cls(d["method"], d["seed"], d["backend"], d["speedup"], d["end_action"],
                   tuple(UavReport.from_json(u) for u in d["uavs"]), d["planned"],
                   None if d["setpoints"] is None else SetpointsReport.from_json(d["setpoints"]), d["error"],
                   d["interrupted"], None if "clock" not in d else ClockReport.from_json(d["clock"]),
                   None if d.get("jobs") is None else JobsSummary.from_json(d["jobs"]),
                   None if d.get("realized") is None else Realized.from_json(d["realized"]),
                   None if "link" not in d else LinkReport.from_json(d["link"]),
                   None if "dispatch_events" not in d else tuple(d["dispatch_events"]),
                   None if "world" not in d else WorldReport.from_json(d["world"]),
                   None if "weather" not in d else WeatherReport.from_json(d["weather"]),
                   None if "mission" not in d else MissionReport.from_json(d["mission"]),
                   control=d.get("control"), resume=d.get("resume"), schema=d["schema"])

    def dumps(self) -> str:
        """The text of ``report.json``."""
        return json.dumps(self.to_json(), indent=1, allow_nan=False) + "\n"

    def write(self, out_dir: Path) -> Path:
        """Write ``out_dir/report.json`` atomically (temporary file, then rename)."""
        path = out_dir / "report.json"
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(self.dumps(), encoding="utf-8")
        tmp.replace(path)
        return path


@dataclass(frozen=True, eq=False)
class FlyReport:
    """What a flight produced: the typed report, where it was written, and the raw result.

    The report's fields read straight through (``flown.realized.objective``, ``flown.uavs[0]``,
    ``flown.jobs``: the :class:`FlightReport` in ``flown.report``); ``data`` is the report as
    the JSON object in ``report.json`` (for callers that read keys).
    """

    report: FlightReport
    path: Path
    result: FlightResult

    @cached_property
    def data(self) -> dict[str, Any]:
        return self.report.to_json()

    @property
    def ok(self) -> bool:
        return self.report.ok

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__") or name == "report":  # copy/pickle probe dunders before the fields exist
            raise AttributeError(name)
        return getattr(self.report, name)

    def __dir__(self) -> list[str]:
        return sorted({*super().__dir__(), *(f.name for f in fields(self.report))})

    def __repr__(self) -> str:
        # Short on purpose: asyncio.Runner's SIGINT check formats the finished main task, result included, and the
        # dataclass repr of a 100-UAV flight (every array of the result) took seconds.
        return f"FlyReport(path={str(self.path)!r}, ok={self.ok})"


def planned_vs_realized(report: FlightReport) -> list[tuple[str, float | None, float | None, float | None]]:
    """Rows (metric, planned, realised, realised/planned) for the printed table."""
    planned = report.planned or {}
    rows = []
    for key in ("objective", "delay_s", "uav_energy_j", "offloaded_bits", "deadline_misses"):
        p = planned.get(key)
        r = None if report.realized is None else getattr(report.realized, key)
        ratio = r / p if (p not in (None, 0) and r is not None and math.isfinite(p)) else None
        rows.append((key, p, r, ratio))
    return rows
