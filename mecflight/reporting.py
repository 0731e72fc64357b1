"""From a flight's raw result to its report: the analysis behind ``report.json``.

:func:`build_report` makes the :class:`~mecflight.report.FlightReport` from a
:class:`~mecflight.bridge.flight.FlightResult` (per UAV: tracking and energy from :mod:`mecflight.tracking`,
setpoint timing, link gaps); :func:`jobs_records` adds the task ledger's ``jobs`` and ``realized``;
:func:`clock_record` the ``clock`` block; :func:`link_record` the ``link`` block. The records themselves,
and what each field means, are in :mod:`mecflight.report`.
"""

from __future__ import annotations

import asyncio
import dataclasses
import itertools
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from planner.model import objective_weights
from planner.plan import Plan

from mecflight.bridge.flight import FlightResult, VehicleRun
from mecflight.report import (ClockReport, DatagramCounts, EventRecord, FlightReport, JobsSummary, LinkGapReport,
                              LinkReport, ProxyCounts, Realized, SetpointsReport, SpeedCheckReport, UavReport)
from mecflight.tracking import energy, json_number as _num, tracking

if TYPE_CHECKING:
    from mecflight.bridge.clock import MissionClock
    from mecflight.bridge.virtual import VirtualNetwork
    from mecflight.dispatch import Ledger
    from mecflight.faults import FaultProxy, LinkFaults

__all__ = ["build_report", "clock_record", "jobs_records", "link_record"]


def _setpoint_timing(run: VehicleRun, result: FlightResult) -> dict[str, Any]:
    sent = run.telemetry.setpoints  # (wall_s, t, index) tuples: fromiter over them, not asarray (a tenth of its time)
    rows = np.fromiter(itertools.chain.from_iterable(sent), dtype=float, count=3 * len(sent)).reshape(-1, 3)
    timeline = rows[rows[:, 2] >= 0]
    out: dict[str, Any] = {"setpoint_rate_hz": None, "setpoint_jitter_p99_ms": None, "setpoint_jitter_p50_ms": None,
                           "setpoints_sent": int(len(rows)), "timeline_setpoints": int(len(timeline)),
                           "prime_setpoints": int(len(rows) - len(timeline))}
    if len(timeline) < 3 or result.setpoints is None:
        return out
    wall = timeline[:, 0]
    k = result.config.speedup
    span = wall[-1] - wall[0]
    if span > 0:
        out["setpoint_rate_hz"] = _num((len(wall) - 1) / (span * k), 4)
    jitter = np.abs(np.diff(wall) - 1.0 / (result.setpoints.rate_hz * k)) * 1e3
    p50, p99 = np.percentile(jitter, [50, 99]).tolist()
    out["setpoint_jitter_p50_ms"] = _num(p50, 4)
    out["setpoint_jitter_p99_ms"] = _num(p99, 4)
    return out


def _gaps(run: VehicleRun, result: FlightResult) -> tuple[LinkGapReport, ...]:
    """The run's link gaps in mission seconds from slot 0 (clock seconds when the timeline never started)."""
    zero = 0.0
    if result.t0_s is not None and result.setpoints is not None:
        zero = result.t0_s + result.setpoints.mission_start_s

    def t(x: float | None) -> float | None:
        return None if x is None else _num(x - zero, 3)

    return tuple(LinkGapReport(start_s=t(g.start_s), end_s=t(g.end_s), duration_s=_num(g.duration_s, 3),
                               heartbeat_gap_s=_num(g.heartbeat_gap_s, 3), detected_s=t(g.detected_s),
                               mode_on_return=g.mode_on_return, resumed=g.resumed, resumed_s=t(g.resumed_s),
                               gave_up=g.gave_up) for g in run.link_gaps)


def _uav(run: VehicleRun, result: FlightResult, urls: Sequence[str]) -> UavReport:
    home = run.frame.home_area_m.tolist() if run.frame is not None else None
    return UavReport(
        id=run.index, name=run.name, url=urls[run.index] if run.index < len(urls) else None,
        autopilot=run.info.autopilot.value if run.info else None, sysid=run.info.sysid if run.info else None,
        home_area_m=tuple(round(x, 3) for x in home) if home else None, clock_rate=_num(run.clock_rate, 4),
        **tracking(run, result), **energy(run, result), **_setpoint_timing(run, result),
        landed=bool(run.landed), lost=bool(run.lost), left_offboard=run.left_offboard, link_gaps=_gaps(run, result),
        resumes=run.resumes, error=run.error, tlog=f"uav{run.index}.tlog",
        events=tuple(EventRecord(_num(t, 3), e) for t, e in run.telemetry.events))


def build_report(result: FlightResult, backend: str, urls: Sequence[str], interrupted: bool = False) -> FlightReport:
    """The report of ``result`` without the clock, jobs and link blocks (``dataclasses.replace`` adds them)."""
    plan, sp = result.plan, result.setpoints
    setpoints = None
    if sp is not None:
        speed = SpeedCheckReport(ok=sp.speed.ok, min_m_s=_num(sp.speed.min_m_s, 4), max_m_s=_num(sp.speed.max_m_s, 4),
                                 low_m_s=sp.speed.low_m_s, high_m_s=sp.speed.high_m_s, detail=sp.speed.describe())
        setpoints = SetpointsReport(rate_hz=sp.rate_hz, samples=int(len(sp.t_s)), duration_s=_num(sp.duration_s, 3),
                                    mission_start_s=_num(sp.mission_start_s, 3), mission_end_s=_num(sp.mission_end_s, 3),
                                    takeoff_alt_m=sp.takeoff_alt_m, speed_check=speed)
    return FlightReport(
        method=plan.method, seed=plan.instance.seed, backend=backend, speedup=result.config.speedup,
        end_action=result.config.end_action, uavs=tuple(_uav(run, result, urls) for run in result.vehicles),
        planned=plan.metrics.to_dict(), setpoints=setpoints,
        error=str(result.error) if result.error is not None else None,
        interrupted=bool(interrupted or result.interrupted))


def jobs_records(ledger: "Ledger | None", plan: Plan, uavs: Sequence[UavReport]) -> dict[str, Any]:
    """``{"jobs": JobsSummary, "realized": Realized}`` for ``dataclasses.replace`` (None when nothing was dispatched)."""
    if ledger is None:
        return {"jobs": None, "realized": None}
    flown = [u.flown_energy_j for u in uavs]
    flown_j = float(sum(f for f in flown if f is not None)) if any(f is not None for f in flown) else None
    r = ledger.realized(flown_j)
    if flown_j is None:
        uav_energy_j, objective = None, None
    else:
        # ρ of what happened, with the plan's own weights: methods compare by outcome, not by promise.
        w = objective_weights(plan.scenario, plan.instance)
        uav_energy_j = r["uav_energy_j"]
        objective = w.delay_per_s * r["delay_s"] + w.energy_per_j * uav_energy_j - w.bits_per_bit * r["offloaded_bits"]
    realized = Realized(delay_s=r["delay_s"], compute_energy_j=r["compute_energy_j"], uav_energy_j=uav_energy_j,
                        offloaded_bits=r["offloaded_bits"], deadline_misses=r["deadline_misses"], objective=objective)
    return {"jobs": JobsSummary(**ledger.summary()), "realized": realized}


def clock_record(clock: "MissionClock", net: "VirtualNetwork | None", wall_s: float) -> dict[str, Any]:
    """``{"clock": ClockReport}`` (and ``speedup: "max"`` when virtual) for ``dataclasses.replace``.

    ``kind`` "virtual" or "wall"; ``setpoint_timing`` says which clock ``setpoint_rate_hz`` and
    ``setpoint_jitter_*_ms`` are measured on ("mission" in virtual time, where jitter is the scheduling error in
    mission time, "wall" otherwise); ``unix_epoch_us`` what mission time 0 is in the tlogs' Unix stamps (µs);
    ``mission_s`` how long the flight took on the mission clock (take-off to landing and the checks
    around them), ``wall_s`` on the wall clock. Virtual runs add the loop's ``jumps`` and the
    in-process network's datagram counts. Call it on the flight's running loop.
    """
    virtual = clock.kind == "virtual"
    jumps, datagrams = None, None
    if virtual:
        jumps = getattr(asyncio.get_running_loop(), "jumps", None)
        if net is not None:
            datagrams = DatagramCounts(**net.stats.as_dict())
    block = ClockReport(kind=clock.kind, setpoint_timing="mission" if virtual else "wall",
                        unix_epoch_us=clock.unix_us(0.0), mission_s=round(clock.now(), 3), wall_s=round(wall_s, 3),
                        jumps=jumps, datagrams=datagrams)
    return {"clock": block, "speedup": "max"} if virtual else {"clock": block}


def link_record(faults: "LinkFaults", link_loss_s: float, give_up_s: float, proxies: "Sequence[FaultProxy]") -> LinkReport:
    """The ``link`` block: the faults (blackouts as [start_s, duration_s] lists), the policy, each proxy's counts."""
    spec = dataclasses.asdict(faults)
    spec["blackouts"] = [list(w) for w in faults.blackouts]
    return LinkReport(faults=spec, time="mission seconds from slot 0", link_loss_s=link_loss_s, give_up_s=give_up_s,
                      proxies=tuple(ProxyCounts(uav=i, forwarded=dict(p.stats.forwarded), dropped=dict(p.stats.dropped),
                                                duplicated=dict(p.stats.duplicated)) for i, p in enumerate(proxies)))

