"""The fly job: plan (or load) → start the built-in SITL unless vehicles are given → fly → report.

``fly(source, ...)`` is what ``mecflight fly`` calls. ``source`` is a scenario
TOML (planned here with ``method``/``seed``), a plan JSON, or None for the
embedded default scenario. Without ``connect`` the built-in SITL runs
in-process, one vehicle per UAV at the plan's start points, on loopback.

Outputs in ``out_dir``: ``report.json`` (schema ``mecflight.flight/1``),
``uav<ID>.tlog`` per vehicle and ``jobs.csv`` (one row per task, see
:mod:`mecflight.dispatch`). ``jobs`` counts the tasks' terminal states and
``realized`` puts the flown mission's delay, UAV energy (compute + flown),
offloaded bits, deadline misses and their ρ with the plan's weights
(``objective``) next to ``planned``. Report fields per UAV:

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
    consecutive timeline setpoint sends, in wall-clock ms;
``landed``  the end action finished with the vehicle on the ground;
``lost``  its HEARTBEAT stopped for ``give_up_s`` during the mission (the
    dispatcher re-routed its work; the end action was commanded best effort);
``link_gaps``  every outage the bridge declared (HEARTBEAT older than
    ``link_loss_s``): ``start_s``/``end_s`` the vehicle's silence (last message
    before, first after), ``duration_s``, ``heartbeat_gap_s``, ``detected_s``,
    ``mode_on_return`` (e.g. ``AUTO.LOITER`` after the autopilot's own
    offboard-loss failsafe), ``resumed``/``resumed_s`` (OFFBOARD/GUIDED taken
    back), ``gave_up``; ``resumes`` counts the re-entries.

Times in ``link_gaps`` and in ``--link-faults blackout=START+DURATION`` are
*mission time*: seconds from slot 0 of the plan (the dispatcher's and the
recording's zero), so ``blackout=20s+3s`` cuts the link from slot 0 + 20 s to
slot 0 + 23 s; before slot 0 (take-off, transit) mission time is negative.

``link`` (with ``link_faults``): the faults injected, the policy's timeouts
and each fault proxy's counts per direction (``up`` vehicle → bridge,
``down`` bridge → vehicle): forwarded, dropped, duplicated.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from planner.constraints import check_constraints
from planner.errors import InputError
from planner.methods import METHODS
from planner.model import propulsion_power_w
from planner.plan import Plan, read_plan
from planner.scenario import Scenario, load_scenario
from sitl.wire import ports_of

from mecflight.app import make_plan
from mecflight.bridge.clock import MissionClock, precise_loop
from mecflight.bridge.virtual import VIRTUAL_INSTANCES, LoopTimer, VirtualMissionClock, VirtualNetwork, clock_block, virtual_loop
from mecflight.bridge.common import ConnectionFactory, Timeouts
from mecflight.bridge.flight import Flight, FlightConfig, FlightResult, ProgressEvent, VehicleRun
from mecflight.bridge.link import parse_url, udp_factory
from mecflight.mission import MissionObserver, jobs_report, parse_edge_executor
from mecflight.setpoints import SpeedCheck, generate_setpoints
from mecflight.faults import FaultProxy, LinkFaults, parse_link_faults

__all__ = ["BACKENDS", "FlyReport", "REPORT_SCHEMA", "build_report", "check_virtual", "fly", "load_plan_source", "sitl_configs"]

REPORT_SCHEMA = "mecflight.flight/1"
# With link faults the built-in SITL sends to its API port + this, where the fault proxy listens and forwards to the
# bridge's usual port (14540+i+offset).
PROXY_PORT_SHIFT = 20
BACKENDS = ("pymavlink", "mavsdk")
PERSONALITIES = ("px4", "ardupilot")


@dataclass(frozen=True, eq=False)
class FlyReport:
    """What a flight produced: the report document, where it was written, and the raw result."""

    data: dict[str, Any]
    path: Path
    result: FlightResult

    @property
    def ok(self) -> bool:
        return self.data["error"] is None and not self.data["interrupted"] and all(
            u["landed"] and not u["lost"] for u in self.data["uavs"])


def default_method() -> str:
    return "jtoratc" if "jtoratc" in METHODS else "local"


def load_plan_source(source: str | Path | Plan | Scenario | None, method: str | None = None, seed: int = 0,
                     progress: Callable[[int, float], None] | None = None) -> Plan:
    """A plan from a plan JSON, a scenario TOML (planned here), a Scenario, or None (the default scenario)."""
    if isinstance(source, Plan):
        return source
    if isinstance(source, (str, Path)) and str(source).endswith(".json"):
        if method is not None:
            raise InputError("--method", method, "only applies when flying a scenario; a plan file has its method")
        return read_plan(source)
    scenario = source if isinstance(source, Scenario) else load_scenario(source)
    method = method or default_method()
    # Only the iterative methods report progress (as `mecflight plan` does it).
    return make_plan(scenario, method, seed, progress=progress if method != "local" else None)


def sitl_configs(plan: Plan, personality: str = "px4", instances: Sequence[int] | None = None):
    """Built-in SITL vehicles for the plan: homes at the start points, the plan's limits and propulsion.

    ``instances`` (default 0 … n−1) are the vehicles' PX4 instance numbers (ports, sysid = instance + 1)."""
    from mecflight.vehicles import vehicle_configs

    return vehicle_configs(plan.scenario, personality, instances)


def fly(
    source: str | Path | Plan | Scenario | None = None,
    *,
    connect: Sequence[str] | None = None,
    speedup: float | str = 1.0,
    out_dir: str | Path = "flight",
    backend: str = "pymavlink",
    method: str | None = None,
    seed: int = 0,
    personality: str = "px4",
    sitl_port_offset: int = 0,
    factory: ConnectionFactory | None = None,
    timeouts: Timeouts | None = None,
    clock_check_wall_s: float = 1.0,
    progress: Callable[[ProgressEvent], None] | None = None,
    plan_progress: Callable[[int, float], None] | None = None,
    on_plan: Callable[[Plan, SpeedCheck], None] | None = None,
    rerun: str | None = None,
    edge_executor: str | None = None,
    say: Callable[[str], None] | None = None,
    link_faults: str | LinkFaults | None = None,
    link_loss_s: float | None = None,
    give_up_s: float | None = None,
    signing_key: bytes | None = None,
) -> FlyReport:
    """Fly a plan and write ``out_dir/report.json`` and ``out_dir/uav<ID>.tlog``.

    Raises :class:`InputError` for bad input (files, URLs, a plan the vehicles
    cannot fly, a speed-up that does not match the vehicles' clocks) and
    KeyboardInterrupt after landing or returning the vehicles on Ctrl-C;
    a failed step is reported in the result (``report.data["error"]``).

    ``link_faults`` (a :func:`~mecflight.faults.parse_link_faults` spec or a
    :class:`LinkFaults`) puts a seeded fault proxy between each built-in SITL vehicle
    and the bridge, both directions, blackouts in mission time (from slot 0).
    ``link_loss_s``/``give_up_s`` override the link-loss policy's
    :class:`Timeouts` (mission seconds). ``signing_key`` (32 bytes) signs the
    bridge's MAVLink 2 and gives the built-in SITL the same key (pymavlink backend only).

    ``speedup="max"`` flies in virtual time (:mod:`mecflight.bridge.virtual`): the built-in SITL, the
    bridge, the dispatcher and the recorder share one virtual mission clock that jumps ahead whenever all
    of them wait, over an in-process network; the result does not depend on the machine's load and two
    runs give the same report. Only with the built-in SITL, the pymavlink backend and the emulated
    edge executor.
    """
    if backend not in BACKENDS:
        raise InputError("--backend", backend, f"unknown backend (known: {', '.join(BACKENDS)})")
    if personality not in PERSONALITIES:
        raise InputError("--personality", personality, f"unknown personality (known: {', '.join(PERSONALITIES)})")
    virtual = speedup == "max"
    if virtual:
        check_virtual(backend, connect, edge_executor)
    elif isinstance(speedup, bool) or not (isinstance(speedup, (int, float)) and math.isfinite(speedup)
                                           and 0 < speedup <= 1000):
        raise InputError("--speedup", str(speedup), "must be a number in (0, 1000] or max")
    faults = _link_faults(link_faults, connect)
    if signing_key is not None:
        if not isinstance(signing_key, (bytes, bytearray)) or len(signing_key) != 32:
            raise InputError("--signing-key-file", "", "the signing key must be 32 bytes")
        if backend == "mavsdk":
            raise InputError("--backend", "mavsdk", "MAVSDK cannot sign MAVLink 2 messages; use --backend pymavlink")
        signing_key = bytes(signing_key)
    timeouts = _policy_timeouts(timeouts or Timeouts(), link_loss_s, give_up_s)
    plan = load_plan_source(source, method, seed, plan_progress)
    n_uav = plan.scenario.uav.count
    if virtual and n_uav > len(VIRTUAL_INSTANCES):
        raise InputError("uav.count", str(n_uav), f"the built-in SITL flies at most {len(VIRTUAL_INSTANCES)} UAVs in "
                         "virtual time (PX4's port layout: instances 0-39, without 10)")
    if not connect and not virtual and n_uav > 10:
        raise InputError("uav.count", str(n_uav), "the built-in SITL flies at most 10 UAVs here: on PX4's port layout "
                         "instance 10's API port (14540+10) is every instance's GCS port (14550); start vehicles "
                         "with `mecflight sitl --instance I` for I != 10 and pass --connect")
    if connect:
        if len(connect) != n_uav:
            raise InputError("--connect", " ".join(connect), f"the plan has {n_uav} UAVs; give one URL per UAV, in order")
        for url in connect:
            parse_url(url)
    # Refuse a plan that breaks the scenario's limits, then an unflyable one, before any vehicle is touched.
    preflight_check(plan, str(source) if isinstance(source, (str, Path)) else "plan")
    nominal = generate_setpoints(plan, source=str(source) if isinstance(source, (str, Path)) else "plan")
    if on_plan is not None:
        on_plan(plan, nominal.speed)
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError("--out", str(out), f"cannot create: {exc.strerror or exc}") from None
    config = FlightConfig(speedup=1.0 if virtual else float(speedup), end_action=plan.scenario.flight.end_action,
                          timeouts=timeouts, clock_check_wall_s=clock_check_wall_s)
    scheduler = parse_edge_executor(edge_executor)
    from mecflight.viz import make_recorder

    loop_timer = LoopTimer()  # the recorder batches on the flight's loop time: virtual in virtual time
    recorder = make_recorder(rerun, layout="flight", announce=say,  # a bad sink fails before any vehicle is touched
                             **({"clock": loop_timer} if virtual else {}))
    client = None
    try:
        if scheduler is not None:
            client = _dask_client(scheduler)
        if recorder.enabled:
            recorder.log_plan(plan, planned_links=False)
        # Ctrl-C cancels the flight, which lands the vehicles
        with asyncio.Runner(loop_factory=virtual_loop if virtual else precise_loop) as runner:
            return runner.run(_fly(plan, list(connect) if connect else None, config, out, backend, personality,
                                   sitl_port_offset, factory, progress, recorder, client, say, faults,
                                   signing_key, loop_timer if virtual else None))
    finally:
        recorder.close()
        if client is not None:
            client.close()


def check_virtual(backend: str, connect, edge_executor: str | None) -> None:
    """``--speedup max`` needs every party on the one virtual clock: refuse what has its own wall clock."""
    if backend == "mavsdk":
        raise InputError("--speedup", "max", "virtual time needs --backend pymavlink (MAVSDK's C++ core runs its "
                         "own wall-clock timers); pass a number")
    if connect:
        raise InputError("--speedup", "max", "virtual time needs the built-in SITL (vehicles behind --connect run "
                         "on the wall clock); pass the vehicles' speed-up")
    if parse_edge_executor(edge_executor) is not None:
        raise InputError("--speedup", "max", "virtual time needs --edge-executor emulated (a Dask cluster runs "
                         "on the wall clock); pass a number")


def _link_faults(spec: str | LinkFaults | None, connect) -> LinkFaults | None:
    if spec is None or spec == "":
        return None
    faults = spec if isinstance(spec, LinkFaults) else parse_link_faults(str(spec))
    if connect:
        raise InputError("--link-faults", str(spec), "injects faults on the built-in SITL's links; drop --connect")
    return faults


def _policy_timeouts(timeouts: Timeouts, link_loss_s: float | None, give_up_s: float | None) -> Timeouts:
    for flag, value in (("--link-loss-s", link_loss_s), ("--give-up-s", give_up_s)):
        if value is not None and not (isinstance(value, (int, float)) and math.isfinite(value) and 0 < value <= 3600):
            raise InputError(flag, str(value), "must be a number of mission seconds in (0, 3600]")
    changes = {k: float(v) for k, v in (("link_loss_s", link_loss_s), ("give_up_s", give_up_s)) if v is not None}
    timeouts = dataclasses.replace(timeouts, **changes)
    if timeouts.give_up_s < timeouts.link_loss_s:
        raise InputError("--give-up-s", f"{timeouts.give_up_s:g}", f"must be at least --link-loss-s "
                         f"({timeouts.link_loss_s:g}): the link is declared down before the vehicle is given up")
    return timeouts


def preflight_check(plan: Plan, source: str) -> None:
    """Raise InputError naming the first violated limit (area, speed, acceleration, separation, CPU, capacity, …).

    There is deliberately no way to force a violating plan onto vehicles.
    """
    report = check_constraints(plan.scenario, plan.instance, plan.decisions)
    first = report.first()
    if first is not None:
        raise InputError(source, first.family, f"{first.where}: exceeds the scenario's limit by {first.amount:.6g} {first.unit}; "
                         "refusing to fly")
    altitude = plan.scenario.uav.altitude_m
    if not 0 < altitude <= 2000:
        raise InputError(source, "scenario.uav.altitude_m", f"{altitude:g} m is outside (0, 2000]; refusing to fly")


def _dask_client(address: str):
    try:
        from distributed import Client

        return Client(address, timeout=10)
    except (OSError, TimeoutError) as exc:
        raise InputError("--edge-executor", address, f"cannot reach the Dask scheduler: {exc}") from None


async def _fly(plan: Plan, connect: list[str] | None, config: FlightConfig, out: Path, backend: str, personality: str,
               port_offset: int, factory: ConnectionFactory, progress, recorder=None, dask_client=None,
               say=None, faults: LinkFaults | None = None, signing_key: bytes | None = None,
               loop_timer: LoopTimer | None = None) -> FlyReport:
    from mecflight.viz import NullRecorder

    wall_t0 = time.perf_counter()
    net: VirtualNetwork | None = None
    if loop_timer is not None:  # virtual time: one loop clock, an in-process network instead of sockets
        loop_timer.bind(asyncio.get_running_loop())
        net = VirtualNetwork()
        clock: MissionClock = VirtualMissionClock()
        if factory is None:
            factory = net.connection_factory()
    else:
        clock = MissionClock(config.speedup)
    factory = factory or udp_factory
    observer = MissionObserver(plan, clock, recorder or NullRecorder(), dask_client=dask_client, say=say)
    fleet = None
    proxies: list[FaultProxy] = []
    flight: Flight | None = None

    def mission_now() -> float:
        """Seconds from slot 0 of the plan (−inf until the timeline is fixed): the blackout windows' clock."""
        r = flight.result if flight is not None else None
        if r is None or r.t0_s is None or r.setpoints is None:
            return -math.inf
        return clock.now() - (r.t0_s + r.setpoints.mission_start_s)

    if connect is None:
        from sitl import Fleet

        n_uav = plan.scenario.uav.count
        shift = PROXY_PORT_SHIFT if faults is not None else 0
        instances = VIRTUAL_INSTANCES[:n_uav] if net is not None else list(range(n_uav))
        fleet = Fleet(sitl_configs(plan, personality, instances), port_offset=port_offset + shift, signing_key=signing_key,
                      **_fleet_clock(net, config))
        endpoint = {"create_endpoint": net.create_datagram_endpoint} if net is not None else {}
        try:
            for i in range(n_uav if faults is not None else 0):
                inst = instances[i]
                proxy = FaultProxy(("127.0.0.1", ports_of(inst, port_offset + shift)["api_remote"]),
                                   ("127.0.0.1", ports_of(inst, port_offset)["api_remote"]), faults if faults.applies_to(i) else LinkFaults(),
                                   mission_now, speedup=config.speedup, **endpoint)
                proxies.append(proxy)
                await proxy.start()
            await fleet.start()
        except OSError as exc:
            for proxy in proxies:
                await proxy.stop()
            raise InputError("sitl", "", f"{exc.strerror or exc}; pass --sitl-port-offset or stop what holds the port") from None
        connect = [f"udpin://127.0.0.1:{ports_of(inst, port_offset)['api_remote']}" for inst in instances]
    backends = [_backend(backend, f"uav{i}", url, clock, factory, out / f"uav{i}.tlog", signing_key)
                for i, url in enumerate(connect)]
    flight = Flight(plan, backends, clock, config, progress, observer=observer)
    link = _link_block(faults, config, proxies) if faults is not None else None
    try:
        result = await flight.run()
        ledger = await observer.finish()
    except BaseException:
        await observer.cancel()
        data = build_report(flight.result, backend, connect, interrupted=True)
        data.update(clock_block(clock, net, time.perf_counter() - wall_t0))
        data.update(jobs_report(observer.dispatcher.ledger if observer.dispatcher else None, plan, data["uavs"]))
        if link is not None:
            data["link"] = _link_block(faults, config, proxies)
        _write(out, data)
        if observer.dispatcher is not None:
            observer.dispatcher.ledger.write_csv(out / "jobs.csv")
        raise
    finally:
        if fleet is not None:
            await fleet.stop()
        for proxy in proxies:
            await proxy.stop()
    data = build_report(result, backend, connect)
    data.update(clock_block(clock, net, time.perf_counter() - wall_t0))
    data.update(jobs_report(ledger, plan, data["uavs"]))
    if link is not None:
        data["link"] = _link_block(faults, config, proxies)
    if ledger is not None:
        ledger.write_csv(out / "jobs.csv")
        data["dispatch_events"] = list(observer.dispatcher.events)
    return FlyReport(data, _write(out, data), result)


def _fleet_clock(net: VirtualNetwork | None, config: FlightConfig) -> dict[str, Any]:
    """The built-in SITL's clock and datagram layer: the loop's (virtual) time on the in-process network, or
    wall time × speed-up on UDP sockets."""
    if net is None:
        return {"speedup": config.speedup}
    from sitl.clock import LoopClock

    return {"clock": LoopClock(), "create_endpoint": net.create_datagram_endpoint}


def _link_block(faults: LinkFaults, config: FlightConfig, proxies: list[FaultProxy]) -> dict[str, Any]:
    spec = dataclasses.asdict(faults)
    spec["blackouts"] = [list(w) for w in faults.blackouts]
    return {"faults": spec, "time": "mission seconds from slot 0", "link_loss_s": config.timeouts.link_loss_s,
            "give_up_s": config.timeouts.give_up_s,
            "proxies": [{"uav": i, "forwarded": dict(p.stats.forwarded), "dropped": dict(p.stats.dropped),
                         "duplicated": dict(p.stats.duplicated)} for i, p in enumerate(proxies)]}


def _backend(kind: str, name: str, url: str, clock, factory: ConnectionFactory, tlog: Path,
             signing_key: bytes | None = None):
    if kind == "mavsdk":
        from mecflight.bridge.mavsdk_backend import MavsdkBackend

        return MavsdkBackend(name, url, clock, factory=factory, tlog_path=str(tlog))
    from mecflight.bridge.pymavlink_backend import PymavlinkBackend

    if signing_key is not None:
        return PymavlinkBackend(name, url, clock, factory=factory, tlog_path=str(tlog), signing_key=signing_key)
    return PymavlinkBackend(name, url, clock, factory=factory, tlog_path=str(tlog))


def _write(out: Path, data: dict[str, Any]) -> Path:
    path = out / "report.json"
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1, allow_nan=False) + "\n", encoding="utf-8")
    tmp.replace(path)
    return path


# ---------------------------------------------------------------------------
# the report


def _num(x: float | None, digits: int = 6) -> float | None:
    """JSON-safe float (NaN/inf become null)."""
    if x is None or not math.isfinite(x):
        return None
    return round(float(x), digits)


def _boot_to_clock(local: np.ndarray) -> tuple[float, float] | None:
    """(slope, intercept) mapping vehicle boot seconds to mission-clock seconds: arrival-time fit, latency floor."""
    if len(local) < 2:
        return None
    recv, boot = local[:, 0], local[:, 1]
    slope, intercept = np.polyfit(boot, recv, 1)
    resid = recv - (slope * boot + intercept)
    return float(slope), float(intercept + np.percentile(resid, 5))


def _hermite(t: np.ndarray, p: np.ndarray, v: np.ndarray, tq: np.ndarray) -> np.ndarray:
    """Cubic Hermite interpolation of positions p (n, d) with velocities v at sorted times t, queried at tq."""
    i = np.clip(np.searchsorted(t, tq) - 1, 0, len(t) - 2)
    h = t[i + 1] - t[i]
    s = np.where(h > 0, (tq - t[i]) / np.where(h > 0, h, 1.0), 0.0)[:, None]
    h = h[:, None]
    h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
    return h00 * p[i] + h10 * h * v[i] + h01 * p[i + 1] + h11 * h * v[i + 1]


def _tracking(run: VehicleRun, result: FlightResult) -> dict[str, Any]:
    sp, plan = result.setpoints, result.plan
    out: dict[str, Any] = {"tracking_rms_m": None, "tracking_max_m": None, "slots_tracked": 0}
    local = np.asarray(run.telemetry.local, dtype=float).reshape(-1, 8)
    if sp is None or result.t0_s is None or run.frame is None or len(local) < 2:
        return out
    fit = _boot_to_clock(local)
    t_flown = fit[0] * local[:, 1] + fit[1] - result.t0_s  # timeline seconds
    order = np.argsort(t_flown, kind="stable")
    t_flown, local = t_flown[order], local[order]
    keep = np.concatenate([[True], np.diff(t_flown) > 0])
    t_flown, local = t_flown[keep], local[keep]
    t_slots = sp.slot_times_s()
    covered = (t_slots >= t_flown[0]) & (t_slots <= t_flown[-1])
    if not covered.any() or len(t_flown) < 2:
        return out
    ned = _hermite(t_flown, local[:, 2:5], local[:, 5:8], t_slots[covered])
    flown = run.frame.to_area(ned)[:, :2]
    planned = plan.decisions.pos_m[run.index][covered]
    err = np.linalg.norm(flown - planned, axis=1)
    out.update(tracking_rms_m=_num(float(np.sqrt(np.mean(err**2))), 4), tracking_max_m=_num(float(err.max()), 4),
               slots_tracked=int(covered.sum()))
    return out


def _energy(run: VehicleRun, result: FlightResult) -> dict[str, Any]:
    plan, sp = result.plan, result.setpoints
    s = plan.scenario
    speed = np.linalg.norm(plan.decisions.vel_m_s[run.index], axis=1)
    planned = float(propulsion_power_w(speed, s.propulsion).sum() * s.time.slot_s)
    out: dict[str, Any] = {"planned_energy_j": _num(planned, 3), "flown_energy_j": None, "flown_energy_total_j": None}
    bat = np.asarray(run.telemetry.battery, dtype=float).reshape(-1, 4)
    bat = bat[np.isfinite(bat[:, 1])] if len(bat) else bat
    if len(bat) == 0:
        return out
    out["flown_energy_total_j"] = _num(float(bat[-1, 1]), 3)
    if sp is None or result.t0_s is None:
        return out
    t = bat[:, 0] - result.t0_s
    start, end = sp.mission_start_s, sp.mission_start_s + s.time.horizon_s
    if t[0] <= start and t[-1] >= end:
        e0, e1 = np.interp([start, end], t, bat[:, 1])
        out["flown_energy_j"] = _num(float(e1 - e0), 3)
    return out


def _setpoint_timing(run: VehicleRun, result: FlightResult) -> dict[str, Any]:
    rows = np.asarray(run.telemetry.setpoints, dtype=float).reshape(-1, 3)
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
    out["setpoint_jitter_p50_ms"] = _num(float(np.percentile(jitter, 50)), 4)
    out["setpoint_jitter_p99_ms"] = _num(float(np.percentile(jitter, 99)), 4)
    return out


def _gaps(run: VehicleRun, result: FlightResult) -> list[dict[str, Any]]:
    """The run's link gaps in mission seconds from slot 0 (clock seconds when the timeline never started)."""
    zero = 0.0
    if result.t0_s is not None and result.setpoints is not None:
        zero = result.t0_s + result.setpoints.mission_start_s

    def t(x: float | None) -> float | None:
        return None if x is None else _num(x - zero, 3)

    return [{"start_s": t(g.start_s), "end_s": t(g.end_s), "duration_s": _num(g.duration_s, 3),
             "heartbeat_gap_s": _num(g.heartbeat_gap_s, 3), "detected_s": t(g.detected_s),
             "mode_on_return": g.mode_on_return, "resumed": g.resumed, "resumed_s": t(g.resumed_s),
             "gave_up": g.gave_up} for g in run.link_gaps]


def build_report(result: FlightResult, backend: str, urls: Sequence[str], interrupted: bool = False) -> dict[str, Any]:
    plan, sp = result.plan, result.setpoints
    uavs = []
    for run in result.vehicles:
        home = run.frame.home_area_m.tolist() if run.frame is not None else None
        entry: dict[str, Any] = {
            "id": run.index,
            "name": run.name,
            "url": urls[run.index] if run.index < len(urls) else None,
            "autopilot": run.info.autopilot.value if run.info else None,
            "sysid": run.info.sysid if run.info else None,
            "home_area_m": [round(x, 3) for x in home] if home else None,
            "clock_rate": _num(run.clock_rate, 4),
        }
        entry.update(_tracking(run, result))
        entry.update(_energy(run, result))
        entry.update(_setpoint_timing(run, result))
        entry.update({
            "landed": bool(run.landed),
            "lost": bool(run.lost),
            "left_offboard": run.left_offboard,
            "link_gaps": _gaps(run, result),
            "resumes": run.resumes,
            "error": run.error,
            "tlog": f"uav{run.index}.tlog",
            "events": [{"t_s": _num(t, 3), "event": e} for t, e in run.telemetry.events],
        })
        uavs.append(entry)
    setpoints = None
    if sp is not None:
        setpoints = {"rate_hz": sp.rate_hz, "samples": int(len(sp.t_s)), "duration_s": _num(sp.duration_s, 3),
                     "mission_start_s": _num(sp.mission_start_s, 3), "mission_end_s": _num(sp.mission_end_s, 3),
                     "takeoff_alt_m": sp.takeoff_alt_m,
                     "speed_check": {"ok": sp.speed.ok, "min_m_s": _num(sp.speed.min_m_s, 4),
                                     "max_m_s": _num(sp.speed.max_m_s, 4), "low_m_s": sp.speed.low_m_s,
                                     "high_m_s": sp.speed.high_m_s, "detail": sp.speed.describe()}}
    return {
        "schema": REPORT_SCHEMA,
        "method": plan.method,
        "seed": plan.instance.seed,
        "backend": backend,
        "speedup": result.config.speedup,
        "end_action": result.config.end_action,
        "uavs": uavs,
        "planned": plan.metrics.to_dict(),
        "setpoints": setpoints,
        "error": str(result.error) if result.error is not None else None,
        "interrupted": bool(interrupted or result.interrupted),
    }
