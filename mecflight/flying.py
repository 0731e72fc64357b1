"""The fly job: plan (or load) → start the built-in SITL unless vehicles are given → fly → report.

``fly(source, ...)`` is what ``mecflight fly`` calls. ``source`` is a scenario
TOML (planned here with ``method``/``seed``), a plan JSON, or None for the
embedded default scenario. Without ``connect`` the built-in SITL runs
in-process, one vehicle per UAV at the plan's start points, on loopback.

Outputs in ``out_dir``: ``report.json`` (schema ``mecflight.flight/1``, the typed
:class:`~mecflight.report.FlightReport`; its fields are defined in :mod:`mecflight.report`),
``uav<ID>.tlog`` per vehicle and ``jobs.csv`` (one row per task, see :mod:`mecflight.dispatch`).
:class:`FlyOptions` holds everything but the source; ``fly(source, **kwargs)`` takes the same fields as keywords.

``world`` (a :mod:`mecflight.world` file or :class:`~mecflight.world.World`) is what the flight meets instead of
the planner's model: the true tasks, the channel, a UAV lost, a link blacked out (docs/flying.md, "Worlds").

Times in ``--link-faults blackout=START+DURATION`` are *mission time*: seconds from slot 0 of the plan (the
dispatcher's and the recording's zero), so ``blackout=20s+3s`` cuts the link from slot 0 + 20 s to slot 0 + 23 s.
"""

from __future__ import annotations

import asyncio
import dataclasses
import math
import signal
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

from planner.errors import InputError
from planner.methods import DEFAULT_METHOD
from planner.plan import Plan, read_plan
from planner.scenario import Scenario, load_scenario
from sitl.wire import PortLayout, ports_of

from mecflight.planning import check_plan, plan as plan_mission
from mecflight.bridge.clock import MissionClock, precise_loop
from mecflight.bridge.virtual import VIRTUAL_INSTANCES, VIRTUAL_LAYOUT, LoopTimer, VirtualMissionClock, VirtualNetwork, virtual_loop
from mecflight.bridge.common import ConnectionFactory, Timeouts
from mecflight.bridge.flight import Flight, FlightConfig, ProgressEvent
from mecflight.bridge.udp import parse_url, udp_factory
from mecflight.observer import MissionObserver, parse_edge_executor
from mecflight.report import REPORT_SCHEMA, FlightReport, FlyReport, WeatherReport, WorldReport
from mecflight.reporting import build_report, clock_record, jobs_records, link_record
from mecflight.setpoints import InfeasibleSegment, SpeedCheck, generate_setpoints, keepout_shortfall
from mecflight.faults import FaultProxy, LinkFaults, parse_link_faults
from mecflight.dispatch import tasks_from_plan
from mecflight.executor import connect as connect_scheduler
from mecflight.outputs import check_output_dir
from mecflight.signals import Interrupted, LoopSignals
from mecflight.tracking import air_record, air_track
from mecflight.world import World, load_world, true_instance, world_configs
from mecflight.control import CONTROLS  # open: the plan's decision per (slot, user); closed: docs/flying.md

__all__ = ["BACKENDS", "MODES", "FlyOptions", "FlyReport", "REPORT_SCHEMA", "build_report", "check_virtual", "fly",
           "load_plan_source", "sitl_configs"]

# With link faults the built-in SITL sends to its API port + this, where the fault proxy listens and forwards to the
# bridge's usual port (14540+i+offset).
PROXY_PORT_SHIFT = 20
BACKENDS = ("pymavlink", "mavsdk")
MODES = ("offboard", "mission")  # setpoint stream, or an uploaded MAVLink mission (mecflight.bridge.mission_mode)
PERSONALITIES = ("px4", "ardupilot")


@dataclass(frozen=True)
class FlyOptions:
    """How to fly (everything :func:`fly` takes besides the source); the defaults are ``mecflight fly``'s.

    ``connect``: one MAVLink URL per UAV (None: the built-in SITL); ``speedup``: mission s per wall s, or
    ``"max"`` for virtual time; ``method``/``seed``: planning when the source is a scenario; ``factory``: the
    bridge's connection factory (tests inject one); ``timeouts`` with ``link_loss_s``/``give_up_s`` overriding
    the link-loss policy's; ``rerun``: a recording sink; ``edge_executor``: ``emulated`` or ``dask://HOST:PORT``;
    ``link_faults``: a :func:`~mecflight.faults.parse_link_faults` spec or :class:`LinkFaults`;
    ``signing_key``: 32 bytes; ``world``: a world file or :class:`~mecflight.world.World` (None: the planner's
    own model); ``control``: ``open`` (the plan's decisions route the real tasks) or ``closed`` (the planner's
    per-slot step on the real tasks at the flown positions and current queues, :mod:`mecflight.control`); ``mode``:
    ``offboard`` (a setpoint stream) or ``mission`` (an uploaded mission, docs/flying.md "Missions"), with ``zones``
    (:class:`~mecflight.export.ExclusionZone`) for its geofence and ``compare`` an offboard flight's report.json
    of the same plan for the report's ``mission.comparison``. ``progress``, ``plan_progress``, ``on_plan`` and ``say`` are the caller's hooks.
    """

    connect: Sequence[str] | None = None
    speedup: float | str = 1.0
    out_dir: str | Path = "flight"
    backend: str = "pymavlink"
    method: str | None = None
    seed: int = 0
    personality: str = "px4"
    sitl_port_offset: int = 0
    factory: ConnectionFactory | None = None
    timeouts: Timeouts | None = None
    clock_check_wall_s: float = 1.0
    progress: Callable[[ProgressEvent], None] | None = None
    plan_progress: Callable[[int, float], None] | None = None
    on_plan: Callable[[Plan, SpeedCheck], None] | None = None
    rerun: str | None = None
    edge_executor: str | None = None
    say: Callable[[str], None] | None = None
    link_faults: str | LinkFaults | None = None
    link_loss_s: float | None = None
    give_up_s: float | None = None
    signing_key: bytes | None = None
    signing_key_file: str | Path | None = None  # where signing_key was read from: run.json records it for --resume
    world: str | Path | World | None = None
    control: str = "open"
    replan_every: int = 10  # closed loop: replan every K slots (0: on events only), docs/flying.md
    replan_budget_s: float = 2.0  # closed loop: a replan's result takes effect this long after its epoch
    mode: str = "offboard"
    zones: Sequence[Any] = ()
    compare: str | Path | None = None
    resume: Any = None  # fly --resume: a mecflight.resume.ResumeContext (mecflight.resume.load_resume)

    @property
    def virtual(self) -> bool:
        return self.speedup == "max"


def load_plan_source(source: str | Path | Plan | Scenario | None, method: str | None = None, seed: int = 0,
                     progress: Callable[[int, float], None] | None = None) -> Plan:
    """A plan from a plan JSON, a scenario TOML (planned here), a Scenario, or None (the default scenario)."""
    if isinstance(source, Plan):
        return source
    if isinstance(source, (str, Path)) and str(source).endswith(".json"):
        if method is not None:
            raise InputError("method", method, "only applies when flying a scenario; a plan file has its method")
        return read_plan(source)
    scenario = source if isinstance(source, Scenario) else load_scenario(source)
    method = method or DEFAULT_METHOD
    # Only the iterative methods report progress (as `mecflight plan` does it).
    return plan_mission(scenario, method, seed, progress=progress if method != "local" else None)


def sitl_configs(plan: Plan, personality: str = "px4", instances: Sequence[int] | None = None):
    """Built-in SITL vehicles for the plan: homes at the start points, the plan's limits and propulsion.

    ``instances`` (default 0 … n−1) are the vehicles' PX4 instance numbers (ports, sysid = instance + 1)."""
    from mecflight.vehicles import vehicle_configs

    return vehicle_configs(plan.scenario, personality, instances)


def fly(source: str | Path | Plan | Scenario | None = None, options: FlyOptions | None = None,
        **kwargs: Any) -> FlyReport:
    """Fly a plan and write ``out_dir/report.json`` and ``out_dir/uav<ID>.tlog``.

    ``options`` (default :class:`FlyOptions`) with any of its fields replaced by ``kwargs``:
    ``fly(plan, speedup="max", out_dir="flight")`` is ``fly(plan, FlyOptions(speedup="max", out_dir="flight"))``.

    Raises :class:`InputError` for bad input (files, URLs, a plan the vehicles
    cannot fly, a speed-up that does not match the vehicles' clocks) and
    :class:`~mecflight.signals.Interrupted` (a KeyboardInterrupt; ``exit_code`` 128 + the signal) on SIGINT,
    SIGTERM or SIGHUP, after landing or returning every armed vehicle and waiting until it is down (a second
    signal stops the wait), with report.json and jobs.csv written; a failed step is reported in the result
    (``report.report.error``).

    ``link_faults`` puts a seeded fault proxy between each built-in SITL vehicle
    and the bridge, both directions, blackouts in mission time (from slot 0).
    ``signing_key`` (32 bytes) signs the bridge's MAVLink 2 and gives the built-in SITL the same key
    (pymavlink backend only).

    ``speedup="max"`` flies in virtual time (:mod:`mecflight.bridge.virtual`): the built-in SITL, the
    bridge, the dispatcher and the recorder share one virtual mission clock that jumps ahead whenever all
    of them wait, over an in-process network; the result does not depend on the machine's load and two
    runs give the same report. Only with the built-in SITL, the pymavlink backend and the emulated
    edge executor.
    """
    opts = dataclasses.replace(options or FlyOptions(), **kwargs)  # an unknown keyword is a TypeError, as before
    backend, connect, speedup = opts.backend, opts.connect, opts.speedup
    if backend not in BACKENDS:
        raise InputError("backend", backend, f"unknown backend (known: {', '.join(BACKENDS)})")
    if opts.personality not in PERSONALITIES:
        raise InputError("personality", opts.personality, f"unknown personality (known: {', '.join(PERSONALITIES)})")
    virtual = opts.virtual
    if virtual:
        check_virtual(backend, connect, opts.edge_executor)
    elif isinstance(speedup, bool) or not (isinstance(speedup, (int, float)) and math.isfinite(speedup)
                                           and 0 < speedup <= 1000):
        raise InputError("speedup", str(speedup), "must be a number in (0, 1000] or max")
    offboard = _mission_options(opts)
    faults = _link_faults(opts.link_faults, connect)
    world = _world(opts.world, opts.control, connect)
    _replan_config(opts)  # bad replan settings fail before anything is planned
    signing_key = opts.signing_key
    if signing_key is not None:
        if not isinstance(signing_key, (bytes, bytearray)) or len(signing_key) != 32:
            raise InputError("signing_key", "", "the signing key must be 32 bytes")
        if backend == "mavsdk":
            raise InputError("backend", "mavsdk", "MAVSDK cannot sign MAVLink 2 messages; use --backend pymavlink")
        signing_key = bytes(signing_key)
    timeouts = _policy_timeouts(opts.timeouts or Timeouts(), opts.link_loss_s, opts.give_up_s)
    # Everything that can be checked is checked before planning: a plan made for nothing is minutes lost.
    out = check_output_dir(opts.out_dir, "out_dir")
    if isinstance(opts.rerun, str):
        from mecflight.viz.sinks import parse_sink

        parse_sink(opts.rerun)
    for url in connect or ():
        _, host, port = parse_url(url)
        try:  # a name that does not resolve fails here, not at bind time after --out was rewritten
            socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
        except socket.gaierror as exc:
            raise InputError("connect", url, f"cannot resolve {host}: {exc.strerror}") from None
    if isinstance(source, (Plan, Scenario)):
        early: Plan | Scenario = source
    elif source is not None and str(source).endswith(".json"):
        early = load_plan_source(source, opts.method)  # reads the plan; refuses a method for it
    else:
        early = load_scenario(source)  # read, not yet planned
    early_scenario = early.scenario if isinstance(early, Plan) else early
    n_uav = early_scenario.uav.count
    if virtual and n_uav > len(VIRTUAL_INSTANCES):
        raise InputError("uav.count", str(n_uav), f"the built-in SITL flies at most {len(VIRTUAL_INSTANCES)} UAVs in "
                         "virtual time (sysids 1-254; 255 is the bridge's)")
    if not connect and not virtual and n_uav > 10:
        raise InputError("uav.count", str(n_uav), "the built-in SITL flies at most 10 UAVs here: on PX4's port layout "
                         "instance 10's API port (14540+10) is every instance's GCS port (14550); start vehicles "
                         "with `mecflight sitl --instance I` for I != 10 and pass --connect")
    if connect:
        if len(connect) != n_uav:
            raise InputError("connect", " ".join(connect), f"the plan has {n_uav} UAVs; give one URL per UAV, in order")
        repeated = next((url for i, url in enumerate(connect) if url in connect[:i]), None)
        if repeated is not None:  # two vehicles on one socket: refused before --out is touched
            raise InputError("connect", repeated, "given twice; give one URL per UAV")
    if faults is not None:
        faults.check(n_uav, early_scenario.time.horizon_s)
    plan = load_plan_source(early, opts.method, opts.seed, opts.plan_progress)
    # Refuse a plan that breaks the scenario's limits, then an unflyable one, before any vehicle is touched.
    preflight_check(plan, str(source) if isinstance(source, (str, Path)) else "plan")
    if world is not None:
        world.check(plan)
    if offboard is not None:
        from mecflight.mission_report import check_comparable

        check_comparable(offboard, plan, str(opts.compare))
    if opts.mode == "mission":  # a fence over a start point, an item no vehicle flies: refused before any upload
        from mecflight.bridge.mission_mode import check_missions
        from mecflight.export import flight_missions

        check_missions(flight_missions(plan, tuple(opts.zones)))
    nominal = generate_setpoints(plan, source=str(source) if isinstance(source, (str, Path)) else "plan")
    speed = nominal.speed
    if not speed.ok:  # the mission promises the band at every setpoint (docs/design.md §6): refuse, like a slot ruckig cannot fly
        raise InfeasibleSegment(str(source) if isinstance(source, (str, Path)) else "plan", speed.worst_uav,
                                speed.worst_slot, f"sampled setpoint speed {speed.worst_speed_m_s:.2f} m/s outside "
                                f"[{speed.low_m_s:g}, {speed.high_m_s:g}] m/s; refusing to fly")
    inside = keepout_shortfall(nominal, plan.scenario.no_fly)
    if inside is not None:  # the checker holds the plan's chords; this holds what the vehicles are sent
        zone, m, t_s, clear_m = inside
        raise InputError(str(source) if isinstance(source, (str, Path)) else "plan", "no_fly",
                         f"UAV {m}'s setpoint at {t_s:.2f} s is {clear_m:.1f} m from zone #{zone + 1} (margin "
                         f"{plan.scenario.no_fly[zone].margin_m:g} m); refusing to fly")
    if opts.on_plan is not None:
        opts.on_plan(plan, nominal.speed)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError("out_dir", str(out), f"cannot create: {exc.strerror or exc}") from None
    config = FlightConfig(speedup=1.0 if virtual else float(speedup), end_action=plan.scenario.flight.end_action,
                          timeouts=timeouts, clock_check_wall_s=opts.clock_check_wall_s, mode=opts.mode,
                          zones=tuple(opts.zones))
    scheduler = parse_edge_executor(opts.edge_executor)
    from mecflight.viz import make_recorder

    loop_timer = LoopTimer()  # the recorder batches on the flight's loop time: virtual in virtual time
    recorder = make_recorder(opts.rerun, layout="flight", announce=opts.say,  # a bad sink fails before any vehicle is touched
                             **({"clock": loop_timer} if virtual else {}))
    client = None
    try:
        if scheduler is not None:
            client = connect_scheduler(scheduler, where="edge_executor", shown=opts.edge_executor)
        if recorder.enabled:
            recorder.log_plan(plan, planned_links=False)
        job = _Job(plan, opts, config, out, faults, signing_key, recorder, client, loop_timer if virtual else None,
                   world, offboard)
        with asyncio.Runner(loop_factory=virtual_loop if virtual else precise_loop) as runner:
            return runner.run(_fly_until_signalled(job))
    finally:
        recorder.close()
        if client is not None:
            client.close()


def check_virtual(backend: str, connect, edge_executor: str | None) -> None:
    """``--speedup max`` needs every party on the one virtual clock: refuse what has its own wall clock."""
    if backend == "mavsdk":
        raise InputError("speedup", "max", "virtual time needs --backend pymavlink (MAVSDK's C++ core runs its "
                         "own wall-clock timers); pass a number")
    if connect:
        raise InputError("speedup", "max", "virtual time needs the built-in SITL (vehicles behind --connect run "
                         "on the wall clock); pass the vehicles' speed-up")
    if parse_edge_executor(edge_executor) is not None:
        raise InputError("speedup", "max", "virtual time needs --edge-executor emulated (a Dask cluster runs "
                         "on the wall clock); pass a number")


def _mission_options(opts: FlyOptions):
    """Check ``mode``/``zones``/``compare``; the offboard flight's report to compare with, or None."""
    if opts.mode not in MODES:
        raise InputError("mode", str(opts.mode), f"unknown mode (known: {', '.join(MODES)})")
    if opts.mode == "mission" and opts.backend == "mavsdk":
        raise InputError("mode", "mission", "needs --backend pymavlink (the MAVSDK backend has no mission client)")
    if opts.mode != "mission" and opts.compare is not None:
        raise InputError("compare", str(opts.compare), "applies to --mode mission only")
    if opts.mode != "mission" and opts.zones:
        raise InputError("zones", "", "apply to --mode mission only (the mission's geofence)")
    if opts.compare is None:
        return None
    import json

    from mecflight.report import FlightReport

    path = Path(opts.compare)
    try:
        return FlightReport.from_json(json.loads(path.read_text(encoding="utf-8")))
    except OSError as exc:
        raise InputError("compare", str(path), f"cannot read: {exc.strerror or exc}") from None
    except (ValueError, KeyError, TypeError) as exc:
        raise InputError("compare", str(path), f"not a mecflight fly report.json ({type(exc).__name__}: {exc})") from None


def _link_faults(spec: str | LinkFaults | None, connect) -> LinkFaults | None:
    if spec is None or spec == "":
        return None
    faults = spec if isinstance(spec, LinkFaults) else parse_link_faults(str(spec))
    if connect:
        raise InputError("link_faults", str(spec), "injects faults on the built-in SITL's links; drop --connect")
    return faults


def _world(spec: str | Path | World | None, control: str, connect) -> World | None:
    if control not in CONTROLS:
        raise InputError("control", str(control), f"unknown control (known: {', '.join(CONTROLS)})")
    if spec is None or spec == "":
        return None
    world = spec if isinstance(spec, World) else load_world(spec)
    if world.has_link_faults and connect:
        raise InputError(world.source, "uav_loss" if world.uav_loss else "blackout",
                         "silences vehicles and cuts links of the built-in SITL; drop --connect")
    if world.has_weather and connect:
        raise InputError(world.source, "wind", "weather and GPS errors are the built-in SITL's; real vehicles "
                         "behind --connect meet real weather: drop --connect")
    return world


def _replan_config(opts: FlyOptions):
    from mecflight.replan import ReplanConfig

    every, budget = opts.replan_every, opts.replan_budget_s
    if isinstance(every, bool) or not isinstance(every, int) or every < 0:
        raise InputError("replan_every", str(every), "must be a whole number of slots >= 0 (0: on events only)")
    if isinstance(budget, bool) or not isinstance(budget, (int, float)) or not (0 <= budget <= 60):
        raise InputError("replan_budget_s", str(budget), "must be a number of mission seconds in [0, 60]")
    return ReplanConfig(every_slots=every, budget_s=float(budget))


def _policy_timeouts(timeouts: Timeouts, link_loss_s: float | None, give_up_s: float | None) -> Timeouts:
    for flag, value in (("link_loss_s", link_loss_s), ("give_up_s", give_up_s)):
        if value is not None and not (isinstance(value, (int, float)) and math.isfinite(value) and 0 < value <= 3600):
            raise InputError(flag, str(value), "must be a number of mission seconds in (0, 3600]")
    changes = {k: float(v) for k, v in (("link_loss_s", link_loss_s), ("give_up_s", give_up_s)) if v is not None}
    timeouts = dataclasses.replace(timeouts, **changes)
    if timeouts.give_up_s < timeouts.link_loss_s:
        raise InputError("give_up_s", f"{timeouts.give_up_s:g}", f"must be at least --link-loss-s "
                         f"({timeouts.link_loss_s:g}): the link is declared down before the vehicle is given up")
    return timeouts


def preflight_check(plan: Plan, source: str, action: str = "fly") -> None:
    """Raise InputError naming the first violated limit (area, speed, acceleration, separation, CPU, capacity, …)
    or stored metrics the decisions do not give; ``action`` ends the line ("refusing to fly").

    There is deliberately no way to force a violating plan onto vehicles (nor into a ground station's missions).
    """
    check = check_plan(plan)
    first = check.constraints.first()
    if first is not None:
        raise InputError(source, first.family, f"{first.where}: exceeds the scenario's limit by {first.amount:.6g} {first.unit}; "
                         f"refusing to {action}")
    if not check.metrics_match:  # the report's "planned" column would be the file's word, not the plan's
        raise InputError(source, "metrics", "the stored values differ from what the plan's decisions give "
                         f"(mecflight evaluate shows both); refusing to {action}")
    altitude = plan.scenario.uav.altitude_m
    if not 0 < altitude <= 2000:
        raise InputError(source, "scenario.uav.altitude_m", f"{altitude:g} m is outside (0, 2000]; "
                         f"refusing to {action}")


@dataclass(frozen=True)
class _Job:
    """One fly job's validated inputs, as :func:`_fly` needs them on the loop."""

    plan: Plan
    opts: FlyOptions
    config: FlightConfig
    out: Path
    faults: LinkFaults | None
    signing_key: bytes | None
    recorder: Any
    dask_client: Any
    loop_timer: LoopTimer | None  # virtual time: bound to the flight's loop
    world: World | None = None
    offboard: Any = None  # --compare: the offboard flight's FlightReport


class _Stop:
    """What SIGINT/SIGTERM/SIGHUP do to a flight: the first cancels it with a landing wait, a second skips the wait
    (the report and ledger are still written)."""

    def __init__(self, task: asyncio.Task, say: Callable[[str], None] | None) -> None:
        self.task, self.say, self.flight = task, say or (lambda line: None), None

    def __call__(self, signum: int, count: int) -> None:
        name = signal.Signals(signum).name
        if count == 1 and self.flight is not None:
            self.say(f"{name}: landing the vehicles, then writing the report (again to stop waiting)")
            self.flight.interrupt()
        elif self.flight is not None:
            self.say(f"{name}: not waiting for the landing; writing what there is")
            self.flight.skip_landing_wait()
            return
        self.task.cancel()


async def _fly_until_signalled(job: _Job) -> FlyReport:
    stop = _Stop(asyncio.current_task(), job.opts.say)
    with LoopSignals(stop) as signals:  # installed whatever the parent's disposition (SIGINT ignored under `&`)
        try:
            return await _fly(job, stop)
        except asyncio.CancelledError:
            if signals.first is None:
                raise
            raise Interrupted(signals.first) from None


async def _fly(job: _Job, stop: _Stop | None = None) -> FlyReport:
    plan, opts, config, out, faults = job.plan, job.opts, job.config, job.out, job.faults
    connect = list(opts.connect) if opts.connect else None
    port_offset, factory = opts.sitl_port_offset, opts.factory
    wall_t0 = time.perf_counter()
    net: VirtualNetwork | None = None
    if job.loop_timer is not None:  # virtual time: one loop clock, an in-process network instead of sockets
        job.loop_timer.bind(asyncio.get_running_loop())
        net = VirtualNetwork()
        clock: MissionClock = VirtualMissionClock()
        if factory is None:
            factory = net.connection_factory()
    else:
        clock = MissionClock(config.speedup)
    factory = factory or udp_factory
    world = job.world
    tasks = tasks_from_plan(plan, true_instance(plan, world)) if world is not None else None
    silenced: dict[int, float] = {}  # uav -> mission time it went silent

    def silence(uav: int) -> None:
        if fleet is not None:
            fleet.silence(uav)
            silenced[uav] = round(mission_now(), 3)
            (opts.say or (lambda line: None))(f"world: uav{uav} goes silent at t={silenced[uav]:.1f}s")

    actions = [(loss.at_s, lambda uav=loss.uav: silence(uav)) for loss in world.uav_loss] if world else []
    if world is not None and world.has_weather:
        actions.append((0.0, lambda: fleet.set_mission_origin() if fleet is not None else None))
    observer = MissionObserver(plan, clock, job.recorder, dask_client=job.dask_client, say=opts.say, world=world,
                               tasks=tasks, actions=actions, control=opts.control,
                               replan=_replan_config(opts), blocking_replans=job.loop_timer is not None)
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
        blackouts = [world.blackouts_of(i) if world is not None else () for i in range(n_uav)]
        proxied = faults is not None or any(blackouts)
        shift = PROXY_PORT_SHIFT if proxied else 0
        instances = VIRTUAL_INSTANCES[:n_uav] if net is not None else list(range(n_uav))
        layout = VIRTUAL_LAYOUT if net is not None else PortLayout.PX4
        fleet = Fleet(world_configs(sitl_configs(plan, opts.personality, instances), world), port_offset=port_offset + shift,
                      signing_key=job.signing_key, layout=layout, **_fleet_clock(net, config))
        endpoint = {"create_endpoint": net.create_datagram_endpoint} if net is not None else {}
        try:
            for i in range(n_uav if proxied else 0):
                inst = instances[i]
                mine = faults if faults is not None and faults.applies_to(i) else LinkFaults()
                mine = dataclasses.replace(mine, blackouts=mine.blackouts + blackouts[i])  # the world's, both ways
                proxy = FaultProxy(("127.0.0.1", ports_of(inst, port_offset + shift, layout)["api_remote"]),
                                   ("127.0.0.1", ports_of(inst, port_offset, layout)["api_remote"]), mine,
                                   mission_now, speedup=config.speedup, **endpoint)
                proxies.append(proxy)
                await proxy.start()
            await fleet.start()
        except OSError as exc:
            for proxy in proxies:
                await proxy.stop()
            raise InputError("sitl", "", f"{exc.strerror or exc}; pass --sitl-port-offset or stop what holds the port") from None
        connect = [f"udpin://127.0.0.1:{ports_of(inst, port_offset, layout)['api_remote']}" for inst in instances]
    from mecflight.resume import ResumedFlight, RunLog, gap_record, merge_history, run_options

    runlog = RunLog(out, plan, connect, run_options(opts, fleet is not None), clock, opts.resume)  # what --resume needs
    observer.journal_factory, observer.timeline_hook = runlog.journal, runlog.on_timeline
    observer.resume_state = opts.resume.journal if opts.resume is not None else None
    backends = [_backend(opts.backend, f"uav{i}", url, clock, factory, runlog.tlog(i), job.signing_key)
                for i, url in enumerate(connect)]
    flight = (Flight(plan, backends, clock, config, opts.progress, observer=observer) if opts.resume is None else
              ResumedFlight(plan, backends, clock, config, opts.progress, observer=observer, resume=opts.resume))
    if stop is not None:
        stop.flight = flight

    def report(result, ledger, interrupted: bool = False) -> FlightReport:
        if opts.resume is not None and result.t0_s is not None:
            merge_history(opts.resume, result.vehicles, result.t0_s)
        r = build_report(result, opts.backend, connect, interrupted=interrupted)
        extra = {**clock_record(clock, net, time.perf_counter() - wall_t0), **jobs_records(ledger, plan, r.uavs)}
        if proxies:
            extra["link"] = link_record(faults or LinkFaults(), config.timeouts.link_loss_s, config.timeouts.give_up_s,
                                        proxies)
        if world is not None:
            extra["world"] = WorldReport.from_json(world.record(plan, tasks, silenced, observer.seed))
        if fleet is not None and world is not None and world.has_weather:
            envs = [fleet.vehicles[i].env for i in range(len(result.vehicles))]  # None: still air, perfect GPS
            extra["weather"] = WeatherReport.from_json(air_record(
                result, [e.truth_log if e else [] for e in envs],
                [(e.wind_mean_ned_m_s, e.wind_max_m_s) if e else ((0.0, 0.0, 0.0), 0.0) for e in envs], r.uavs))
            if job.recorder.enabled:
                for run, env in zip(result.vehicles, envs):
                    track = air_track(run, result, env.truth_log) if env else None
                    if track is not None:
                        job.recorder.log_air_track(run.index, *track)
        if opts.control != "open":
            extra["control"] = observer.control_record()
        if opts.resume is not None:
            d = observer.dispatcher
            extra["resume"] = gap_record(opts.resume, flight, d.resumed_at_s if d is not None else None)
            extra["uavs"] = tuple(dataclasses.replace(u, tlog=runlog.tlog(u.id).name) for u in r.uavs)
        if config.mode == "mission":
            from mecflight.mission_report import mission_record

            realized = extra.get("realized")
            extra.update(mission_record(result, realized.objective if realized is not None else None, job.offboard,
                                        str(opts.compare) if opts.compare is not None else None))
        return dataclasses.replace(r, **extra)

    try:
        result = await flight.run()
        if fleet is not None:  # every vehicle's sequence is over and the links are closed: no one would hear the
            await fleet.stop()  # built-in SITL while the edge jobs drain (a quarter of a 39-UAV run's mission time)
        ledger = await observer.finish()
    except BaseException:
        await observer.cancel()
        ledger = observer.dispatcher.ledger if observer.dispatcher else None
        if opts.resume is None or flight.result.t0_s is not None:  # a resume that never joined leaves DIR as it was
            report(flight.result, ledger, interrupted=True).write(out)
            if ledger is not None:
                ledger.write_csv(out / "jobs.csv")
            runlog.finish()
        raise
    finally:
        if fleet is not None:
            await fleet.stop()
        for proxy in proxies:
            await proxy.stop()
    doc = report(result, ledger)
    if ledger is not None:
        ledger.write_csv(out / "jobs.csv")
        doc = dataclasses.replace(doc, dispatch_events=tuple(observer.dispatcher.events))
    path = doc.write(out)
    runlog.finish()  # last: killed before this, the run can still be resumed (and lands at once)
    return FlyReport(doc, path, result)


def _fleet_clock(net: VirtualNetwork | None, config: FlightConfig) -> dict[str, Any]:
    """The built-in SITL's clock and datagram layer: the loop's (virtual) time on the in-process network, or
    wall time × speed-up on UDP sockets."""
    if net is None:
        return {"speedup": config.speedup}
    from sitl.clock import LoopClock

    return {"clock": LoopClock(), "create_endpoint": net.create_datagram_endpoint}


def _backend(kind: str, name: str, url: str, clock, factory: ConnectionFactory, tlog: Path,
             signing_key: bytes | None = None):
    if kind == "mavsdk":
        from mecflight.bridge.mavsdk_backend import MavsdkBackend

        return MavsdkBackend(name, url, clock, factory=factory, tlog_path=str(tlog))
    from mecflight.bridge.pymavlink_backend import PymavlinkBackend

    if signing_key is not None:
        return PymavlinkBackend(name, url, clock, factory=factory, tlog_path=str(tlog), signing_key=signing_key)
    return PymavlinkBackend(name, url, clock, factory=factory, tlog_path=str(tlog))
