"""What a flight's telemetry says about tracking and energy: the analysis behind report.json's ``uavs`` and ``weather``.

``tracking``: the estimate (LOCAL_POSITION_NED, what any autopilot reports) against the plan at slot
boundaries; ``energy``: the plan's propulsion energy and the battery's over the same horizon;
``air_record``: with a world that has weather, the in-process SITL's *true* positions (which no
MAVLink message carries) against the plan too, the wind each vehicle met, and planned against flown
energy (docs/design.md §11.8).
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from planner.model import airspeed_m_s, propulsion_power_w

from mecflight.bridge.common import BatteryReading, PositionVelocityNed, columns
from mecflight.bridge.flight import FlightResult, VehicleRun

__all__ = ["air_record", "air_track", "boot_to_clock", "energy", "hermite", "json_number", "tracking"]


def json_number(x: float | None, digits: int = 6) -> float | None:
    """JSON-safe float (NaN/inf become null)."""
    if x is None or not math.isfinite(x):
        return None
    return round(float(x), digits)


def boot_to_clock(local: PositionVelocityNed) -> tuple[float, float] | None:
    """(slope, intercept) mapping vehicle boot seconds to mission-clock seconds: arrival-time fit, latency floor.
    ``local``: LOCAL_POSITION_NED rows as :func:`~mecflight.bridge.common.columns`."""
    if len(local.t_s) < 2:
        return None
    recv, boot = local.t_s, local.boot_s
    slope, intercept = np.polyfit(boot, recv, 1)
    resid = recv - (slope * boot + intercept)
    return float(slope), float(intercept + np.percentile(resid, 5))


def hermite(t: np.ndarray, p: np.ndarray, v: np.ndarray, tq: np.ndarray) -> np.ndarray:
    """Cubic Hermite interpolation of positions p (n, d) with velocities v at sorted times t, queried at tq."""
    i = np.clip(np.searchsorted(t, tq) - 1, 0, len(t) - 2)
    h = t[i + 1] - t[i]
    s = np.where(h > 0, (tq - t[i]) / np.where(h > 0, h, 1.0), 0.0)[:, None]
    h = h[:, None]
    h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
    return h00 * p[i] + h10 * h * v[i] + h01 * p[i + 1] + h11 * h * v[i + 1]


def tracking(run: VehicleRun, result: FlightResult) -> dict[str, Any]:
    sp, plan = result.setpoints, result.plan
    out: dict[str, Any] = {"tracking_rms_m": None, "tracking_max_m": None, "slots_tracked": 0}
    local = columns(run.telemetry.local, PositionVelocityNed)
    if sp is None or result.t0_s is None or run.frame is None or len(local.t_s) < 2:
        return out
    fit = boot_to_clock(local)
    t_flown = fit[0] * local.boot_s + fit[1] - result.t0_s  # timeline seconds
    order = np.argsort(t_flown, kind="stable")
    t_flown, pos, vel = t_flown[order], local.ned_m[order], local.vel_ned_m_s[order]
    keep = np.concatenate([[True], np.diff(t_flown) > 0])
    t_flown, pos, vel = t_flown[keep], pos[keep], vel[keep]
    t_slots = sp.slot_times_s()
    covered = (t_slots >= t_flown[0]) & (t_slots <= t_flown[-1])
    if not covered.any() or len(t_flown) < 2:
        return out
    ned = hermite(t_flown, pos, vel, t_slots[covered])
    flown = run.frame.to_area(ned)[:, :2]
    planned = plan.decisions.pos_m[run.index][covered]
    err = np.linalg.norm(flown - planned, axis=1)
    out.update(tracking_rms_m=json_number(float(np.sqrt(np.mean(err**2))), 4), tracking_max_m=json_number(float(err.max()), 4),
               slots_tracked=int(covered.sum()))
    return out


def energy(run: VehicleRun, result: FlightResult) -> dict[str, Any]:
    plan, sp = result.plan, result.setpoints
    s = plan.scenario
    speed = airspeed_m_s(plan.decisions.vel_m_s[run.index], s)  # in the plan's forecast wind
    planned = float(propulsion_power_w(speed, s.propulsion).sum() * s.time.slot_s)
    out: dict[str, Any] = {"planned_energy_j": json_number(planned, 3), "flown_energy_j": None, "flown_energy_total_j": None}
    bat = columns(run.telemetry.battery, BatteryReading)
    reported = np.isfinite(bat.energy_consumed_j)
    t_s, energy_j = bat.t_s[reported], bat.energy_consumed_j[reported]
    if len(t_s) == 0:
        return out
    out["flown_energy_total_j"] = json_number(float(energy_j[-1]), 3)
    if sp is None or result.t0_s is None:
        return out
    t, e = _counter_ticks(t_s - result.t0_s, energy_j)
    start, end = sp.mission_start_s, sp.mission_start_s + s.time.horizon_s
    if t[0] <= start and t[-1] >= end:
        e0, e1 = np.interp([start, end], t, e)
        out["flown_energy_j"] = json_number(float(e1 - e0), 3)
    return out


def _counter_ticks(t: np.ndarray, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """BATTERY_STATUS counts energy in 100 J steps: a staircase interpolated between reports is off by up to a step
    at each end of the horizon (1.4 % of a 40 s flight). The counter's ticks are where the true energy crossed
    each step: the first report of each new value, placed halfway since the report before it."""
    tick = np.concatenate([[True], np.diff(e) != 0])
    idx = np.nonzero(tick)[0]
    if len(idx) < 3:
        return t, e
    tt = np.where(idx > 0, 0.5 * (t[idx] + t[np.maximum(idx - 1, 0)]), t[idx])
    return np.append(tt, t[-1]), np.append(e[idx], e[-1])


def air_record(result: FlightResult, truth_logs: Sequence[Sequence[tuple[float, ...]]],
               winds: Sequence[tuple[tuple[float, float, float], float]], uavs: Sequence[Any]) -> dict[str, Any]:
    """report.json's ``weather`` block: per UAV, true and estimated tracking, the wind met, planned vs flown energy.

    ``truth_logs[i]``: (sim s, north, east, down, battery J used, wind N, E, D) rows of vehicle i's true state (sim seconds =
    its boot clock, which the telemetry fit maps to the mission clock); ``flown_energy_sitl_j`` is the battery
    energy over the plan's horizon from those exact values (BATTERY_STATUS counts in 100 J steps); ``winds[i]``: (mean NED wind, max horizontal
    wind) while airborne; ``uavs``: the report's :class:`~mecflight.report.UavReport` entries.
    """
    rows = []
    for run, log, (mean, peak), uav in zip(result.vehicles, truth_logs, winds, uavs):
        true_rms = true_max = sitl_j = None
        timed = _truth_on_timeline(run, result, log)
        if timed is not None:
            t_true, truth = timed
            sp, plan = result.setpoints, result.plan
            t_slots = sp.slot_times_s()
            covered = (t_slots >= t_true[0]) & (t_slots <= t_true[-1])
            if covered.any():
                ned = np.stack([np.interp(t_slots[covered], t_true, truth[:, k]) for k in (1, 2, 3)], axis=1)
                err = np.linalg.norm(run.frame.to_area(ned)[:, :2] - plan.decisions.pos_m[run.index][covered], axis=1)
                true_rms, true_max = float(np.sqrt(np.mean(err ** 2))), float(err.max())
            start, end = sp.mission_start_s, sp.mission_start_s + plan.scenario.time.horizon_s
            if t_true[0] <= start and t_true[-1] >= end:
                e0, e1 = np.interp([start, end], t_true, truth[:, 4])
                sitl_j = float(e1 - e0)
        planned, flown = uav.planned_energy_j, uav.flown_energy_j
        rows.append({"uav": run.index, "tracking_true_rms_m": json_number(true_rms, 4),
                     "tracking_true_max_m": json_number(true_max, 4),
                     "tracking_estimate_rms_m": uav.tracking_rms_m, "tracking_estimate_max_m": uav.tracking_max_m,
                     "wind_mean_ned_m_s": [json_number(x, 3) for x in mean],
                     "wind_mean_m_s": json_number(math.hypot(mean[0], mean[1]), 3), "wind_max_m_s": json_number(peak, 3),
                     "planned_energy_j": planned, "flown_energy_j": flown, "flown_energy_sitl_j": json_number(sitl_j, 3),
                     "flown_over_planned": json_number(sitl_j / planned, 5) if sitl_j is not None and planned else None})
    return {"uavs": rows}


def air_track(run: VehicleRun, result: FlightResult, log: Sequence[tuple[float, ...]]
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """A truth log on the mission clock in the area frame: (t (K,) mission s from slot 0, true (K, 3), wind (K, 3)).

    None when the log or the telemetry fit is missing."""
    timed = _truth_on_timeline(run, result, log)
    if timed is None:
        return None
    t, truth = timed
    wind_ned = truth[:, 5:8]
    wind = np.stack([wind_ned[:, 1], wind_ned[:, 0], -wind_ned[:, 2]], axis=1)  # NED → x east, y north, z up
    return t - result.setpoints.mission_start_s, run.frame.to_area(truth[:, 1:4]), wind


def _truth_on_timeline(run: VehicleRun, result: FlightResult, log: Sequence[tuple[float, ...]]
                       ) -> tuple[np.ndarray, np.ndarray] | None:
    """(timeline s (K,), the log's rows (K, 8)): sim seconds through the telemetry's boot-to-clock fit, as the
    reported positions are timed. None without a log, telemetry, a timeline or a frame."""
    local = columns(run.telemetry.local, PositionVelocityNed)
    if len(log) < 2 or len(local.t_s) < 2 or result.t0_s is None or result.setpoints is None or run.frame is None:
        return None
    fit = boot_to_clock(local)
    truth = np.asarray(log, dtype=float)
    return fit[0] * truth[:, 0] + fit[1] - result.t0_s, truth
