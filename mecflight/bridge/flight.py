"""Fly a plan on a fleet: one asyncio task per vehicle, on one mission clock.

Each vehicle task runs DESIGN §5's sequence; two rendezvous tie them together:

1. heartbeat → stream rates → clock check (the vehicle's time_boot_ms must run
   at ``speedup`` × wall, or the run is refused) → home;
2. *all homes in*: the fleet's setpoints are generated from the measured homes
   (pure, milliseconds) and mapped into each vehicle's LOCAL_NED;
3. arm → take-off → stream the first setpoint for ≥ ``prime_s`` → OFFBOARD (PX4)
   or GUIDED (ArduPilot);
4. *all in offboard*: the timeline's t = 0 is fixed for every vehicle;
5. follow: setpoint k is sent at t0 + k / rate; a vehicle whose HEARTBEAT stops
   for ``link_loss_s`` is marked lost, one that leaves OFFBOARD/GUIDED is left
   to its autopilot; 6. RTL or land, and wait until it is down.

Failure of any step in any vehicle cancels the others; cancellation (also
Ctrl-C) commands the end action on every vehicle that armed before the task
exits. The result keeps everything recorded so far.
"""

from __future__ import annotations

import asyncio
import gc
import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from planner.errors import InputError
from planner.plan import Plan

from mecflight.bridge.common import FlightError, Timeouts, VehicleBackend, VehicleInfo
from mecflight.frames import Geodetic, VehicleFrame
from mecflight.setpoints import TAKEOFF_ALT_M, Phase, Setpoints, generate_setpoints

__all__ = ["Flight", "FlightConfig", "FlightResult", "ProgressEvent", "VehicleRun", "fly_fleet"]

DEFAULT_RATES_HZ = {
    "LOCAL_POSITION_NED": 20.0,
    "GLOBAL_POSITION_INT": 5.0,
    "BATTERY_STATUS": 2.0,
    "EXTENDED_SYS_STATE": 2.0,
    "ATTITUDE": 5.0,
}


@dataclass(frozen=True)
class FlightConfig:
    speedup: float = 1.0
    end_action: str = "land"  # or "rtl"
    takeoff_alt_m: float = TAKEOFF_ALT_M
    prime_s: float = 1.0  # setpoints streamed before asking for OFFBOARD
    timeouts: Timeouts = Timeouts()
    stream_rates_hz: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_RATES_HZ))
    clock_check_wall_s: float = 1.0  # wall time over which time_boot_ms is compared with the clock
    speedup_tolerance: float = 0.2  # refuse when the vehicle clock runs outside speedup × (1 ± this)
    setpoint_rate_hz: float | None = None  # None: the scenario's flight.setpoint_rate_hz
    progress_interval_s: float = 5.0  # mission seconds between status lines (at least 1 s wall)


@dataclass(frozen=True)
class ProgressEvent:
    """``vehicle`` None for fleet-wide status; ``t_s`` mission seconds since the timeline started (or NaN before)."""

    t_s: float
    vehicle: str | None
    step: str
    detail: str = ""


@dataclass
class VehicleRun:
    index: int
    name: str
    backend: VehicleBackend
    step: str = "connect"
    info: VehicleInfo | None = None
    frame: VehicleFrame | None = None
    clock_rate: float | None = None
    armed_once: bool = False
    prime_count: int = 0
    sent: int = 0  # timeline setpoints sent
    lost: bool = False
    landed: bool = False
    left_offboard: str | None = None
    error: str | None = None
    ned: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # (n_sample, 3) pos, vel, acc in LOCAL_NED

    @property
    def telemetry(self):
        return self.backend.telemetry


@dataclass
class FlightResult:
    plan: Plan
    config: FlightConfig
    vehicles: list[VehicleRun]
    setpoints: Setpoints | None = None
    t0_s: float | None = None  # mission-clock time of the timeline's t = 0
    error: Exception | None = None
    interrupted: bool = False


class FlightObserver:
    """Hooks for what rides along a flight (job dispatch, visualisation); the default does nothing.

    Called on the flight's event loop; they must not block. Times are mission-clock seconds.
    """

    def on_timeline(self, t0_s: float, setpoints: Setpoints, runs: list[VehicleRun]) -> None:
        """The shared timeline starts at clock time ``t0_s`` (its t = 0)."""

    def on_setpoint(self, run: VehicleRun, k: int, t_s: float) -> None:
        """Timeline sample ``k`` (timeline time ``t_s``) was sent to ``run``."""

    def on_event(self, run: VehicleRun | None, step: str, detail: str, clock_s: float) -> None:
        """A step of the sequence (``lost`` when a vehicle's link is given up)."""


class _Rendezvous:
    """Wait until all n parties arrived; the last one runs ``action(values)`` and everyone gets its result."""

    def __init__(self, n: int, action: Callable[[list], object]) -> None:
        self.n = n
        self.action = action
        self.values: dict[int, object] = {}
        self.done: asyncio.Future = asyncio.get_running_loop().create_future()

    async def arrive(self, i: int, value: object = None):
        self.values[i] = value
        if len(self.values) == self.n and not self.done.done():
            try:
                self.done.set_result(self.action([self.values[k] for k in range(self.n)]))
            except Exception as exc:  # noqa: BLE001 - handed to every party
                self.done.set_exception(exc)
        return await asyncio.shield(self.done)


async def check_clock(run: VehicleRun, clock, config: FlightConfig) -> float:
    """The vehicle's time_boot_ms rate in mission seconds per wall second; refuse a mismatch with --speedup."""
    tel = run.telemetry
    n0 = len(tel.clock)
    await asyncio.sleep(config.clock_check_wall_s)
    rows = np.asarray(tel.clock[n0:], dtype=float).reshape(-1, 2)
    if len(rows) < 5 or rows[-1, 0] - rows[0, 0] < 0.5 * config.clock_check_wall_s:
        raise FlightError(run.name, "clock", f"too few time-stamped messages ({len(rows)}) in "
                          f"{config.clock_check_wall_s:g} s wall to check the vehicle's clock")
    rate = float(np.polyfit(rows[:, 0] - rows[0, 0], rows[:, 1], 1)[0])
    k = config.speedup
    if not abs(rate / k - 1.0) <= config.speedup_tolerance:
        raise InputError("--speedup", f"{k:g}", f"{run.name}'s clock (time_boot_ms) runs at {rate:.3g}x wall time; "
                         f"pass --speedup {rate:.3g} or start the vehicles at {k:g}x")
    return rate


async def fly_fleet(plan: Plan, backends: list[VehicleBackend], clock, config: FlightConfig = FlightConfig(),
                    progress: Callable[[ProgressEvent], None] | None = None) -> FlightResult:
    """Fly ``plan`` with one backend per UAV (in plan order); see :class:`Flight`."""
    return await Flight(plan, backends, clock, config, progress).run()


class Flight:
    """One flight. ``result`` fills as it goes, so it is there even after a cancellation.

    :meth:`run` does not raise for a failed step (see ``result.error``); it
    raises :class:`InputError` for a speed-up mismatch or an unflyable plan
    (after cleaning up), and re-raises cancellation (Ctrl-C) after the
    vehicles were told to land or return.
    """

    def __init__(self, plan: Plan, backends: list[VehicleBackend], clock, config: FlightConfig = FlightConfig(),
                 progress: Callable[[ProgressEvent], None] | None = None, observer: "FlightObserver | None" = None) -> None:
        n = plan.scenario.uav.count
        if len(backends) != n:
            raise InputError("--connect", "", f"the plan has {n} UAVs but {len(backends)} vehicles were given")
        self.plan, self.backends, self.clock, self.config, self.progress = plan, backends, clock, config, progress
        self.observer = observer or FlightObserver()
        self.result = FlightResult(plan, config, [VehicleRun(i, b.name, b) for i, b in enumerate(backends)])

    async def run(self) -> FlightResult:
        plan, backends, clock, config, progress = self.plan, self.backends, self.clock, self.config, self.progress
        result = self.result
        runs = result.vehicles
        scenario = plan.scenario
        n = scenario.uav.count
        origin = Geodetic.from_origin(scenario.origin)
        timeouts = config.timeouts
        say = progress or (lambda event: None)
        observer = self.observer
        t0_holder: dict[str, float] = {}

        def timeline_t() -> float:
            return clock.now() - t0_holder["t0"] if "t0" in t0_holder else math.nan

        def event(run: VehicleRun | None, step: str, detail: str = "", set_step: bool = True) -> None:
            if run is not None:
                if set_step:
                    run.step = step
                run.telemetry.events.append((clock.now(), step + (f": {detail}" if detail else "")))
            say(ProgressEvent(timeline_t(), run.name if run else None, step, detail))
            observer.on_event(run, step, detail, clock.now())

        def make_setpoints(frames: list[VehicleFrame]) -> Setpoints:
            homes = np.array([f.home_area_m for f in frames])
            start = np.column_stack([homes[:, :2], homes[:, 2] + config.takeoff_alt_m])
            sp = generate_setpoints(plan, start_pos_m=start, rate_hz=config.setpoint_rate_hz,
                                    takeoff_alt_m=config.takeoff_alt_m)
            result.setpoints = sp
            for run, frame in zip(runs, frames):
                i = run.index
                run.ned = (frame.to_local_ned(sp.pos_m[i]), frame.vector_to_ned(sp.vel_m_s[i]), frame.vector_to_ned(sp.acc_m_s2[i]))
            return sp

        def fix_t0(_: list) -> float:
            rate = result.setpoints.rate_hz
            t0 = clock.now() + 2.0 / rate
            t0_holder["t0"] = t0
            result.t0_s = t0
            observer.on_timeline(t0, result.setpoints, runs)
            return t0

        home_gate = _Rendezvous(n, make_setpoints)
        offboard_gate = _Rendezvous(n, fix_t0)

        async def prime(run: VehicleRun, sp: Setpoints, started: asyncio.Future) -> None:
            """Stream the first setpoint until the timeline starts; ``started`` gets the first send's time."""
            pos, vel, acc = run.ned
            period = 1.0 / sp.rate_hz
            t = clock.now()
            while "t0" not in t0_holder or t < t0_holder["t0"] - 0.5 * period:
                await run.backend.send_setpoint(t, -1, pos[0], vel[0], acc[0])
                if not started.done():
                    started.set_result(clock.now())
                run.prime_count += 1
                t += period
                await clock.sleep_until(t)

        async def follow(run: VehicleRun, sp: Setpoints, t0: float) -> None:
            pos, vel, acc = run.ned
            tel, b = run.telemetry, run.backend
            mission_logged = False
            for k, tk in enumerate(sp.t_s):
                await clock.sleep_until(t0 + tk)
                now = clock.now()
                if now - tel.last_heartbeat_t > timeouts.link_loss_s:
                    run.lost = True
                    event(run, "lost", f"no HEARTBEAT for {now - tel.last_heartbeat_t:.1f} s")
                    return
                if not b.in_offboard():
                    run.left_offboard = getattr(b, "mode", lambda: "?")()
                    event(run, "left offboard", f"autopilot switched to {run.left_offboard}; no longer following")
                    return
                await b.send_setpoint(tk, k, pos[k], vel[k], acc[k])
                run.sent += 1
                observer.on_setpoint(run, k, tk)
                if not mission_logged and sp.phase[run.index, k] == Phase.MISSION:
                    mission_logged = True
                    event(run, "mission", f"slot 0 at t = {tk:.1f} s", set_step=False)

        def land_timeout(run: VehicleRun) -> float:
            if timeouts.land_s is not None:
                return timeouts.land_s
            extra = 0.0
            if config.end_action == "rtl" and run.ned is not None:
                extra = float(np.linalg.norm(run.ned[0][-1, :2] - run.frame.home_local_ned_m[:2])) / 5.0
            return 60.0 + 2.0 * scenario.uav.altitude_m + extra

        async def end_safely(run: VehicleRun) -> None:
            """Best effort on the way out: command the end action, bounded."""
            try:
                await asyncio.wait_for(run.backend.end(config.end_action, timeouts.command_s), clock.wall_s(timeouts.command_s) + 1.0)
                event(run, config.end_action, "commanded on abort")
            except (FlightError, asyncio.TimeoutError, OSError) as exc:
                event(run, config.end_action, f"could not command on abort: {exc}")

        async def vehicle(run: VehicleRun) -> None:
            b = run.backend
            try:
                event(run, "heartbeat")
                run.info = await b.connect(timeouts.heartbeat_s)
                event(run, "connected", f"sysid {run.info.sysid}, {run.info.autopilot.value}")
                run.step = "stream rates"
                await b.set_streams(config.stream_rates_hz, timeouts.streams_s)
                run.step = "clock"
                run.clock_rate = await check_clock(run, clock, config)
                run.step = "home"
                home, home_local = await b.request_home(timeouts.home_s)
                run.frame = VehicleFrame.from_home(origin, home, home_local)
                x, y, _ = run.frame.home_area_m
                event(run, "home", f"({x:.1f}, {y:.1f}) m in the area")
                sp = await home_gate.arrive(run.index, run.frame)
                run.step = "arm"
                run.armed_once = True  # from here on, leaving means landing
                await b.arm(timeouts.arm_s)
                event(run, "armed")
                run.step = "takeoff"
                await b.takeoff(config.takeoff_alt_m, home, scenario.flight.takeoff_timeout_s)
                event(run, "airborne", f"{config.takeoff_alt_m:g} m")
                run.step = "offboard"
                started = asyncio.get_running_loop().create_future()
                primer = asyncio.create_task(prime(run, sp, started), name=f"{run.name}-prime")
                try:
                    await clock.sleep_until(await started + config.prime_s)
                    await b.start_offboard(timeouts.offboard_s)
                    event(run, "offboard")
                    t0 = await offboard_gate.arrive(run.index)
                    await primer
                finally:
                    primer.cancel()
                run.step = "follow"
                await follow(run, sp, t0)
                if run.lost:
                    await end_safely(run)
                    return
                event(run, config.end_action)
                await b.end(config.end_action, timeouts.command_s * 2)
                await b.wait_landed(land_timeout(run), clock)
                run.landed = True
                event(run, "landed")
            except BaseException as exc:
                if isinstance(exc, FlightError):
                    run.error = str(exc)
                if run.armed_once and not run.landed:
                    await asyncio.shield(end_safely(run))
                raise

        async def status() -> None:
            interval = max(1.0, clock.wall_s(config.progress_interval_s))
            while True:
                await asyncio.sleep(interval)
                parts = []
                for run in runs:
                    detail = run.step
                    if run.step == "follow" and result.setpoints is not None and run.sent:
                        k = run.sent - 1
                        ph = Phase(result.setpoints.phase[run.index, k]).name.lower()
                        tk = result.setpoints.t_s[k]
                        if ph == "mission":
                            ph = f"slot {int((tk - result.setpoints.mission_start_s) // result.setpoints.slot_s)}"
                        err = ""
                        if run.telemetry.local:
                            flown = np.array(run.telemetry.local[-1][2:5])
                            err = f", {np.linalg.norm(flown[:2] - run.ned[0][k, :2]):.1f} m off"
                        detail = f"{ph}{err}"
                    parts.append(f"{run.name} {detail}")
                say(ProgressEvent(timeline_t(), None, "status", " | ".join(parts)))

        for b in backends:
            await b.open()
        # Everything alive now (imports, the plan, numpy, the dialect tables) goes to the permanent generation, so a
        # full collection during the flight walks only what the flight allocated: measured, a gen-2 pass over an
        # unfrozen heap holding the planner's imports stalls the loop for ~70 ms, all setpoint streams at once.
        _freeze_heap()
        status_task = asyncio.create_task(status(), name="fleet-status")
        try:
            async with asyncio.TaskGroup() as group:
                for run in runs:
                    group.create_task(vehicle(run), name=f"{run.name}-flight")
        except BaseExceptionGroup as group_error:
            leaves = _leaves(group_error)
            bad_input = [e for e in leaves if isinstance(e, InputError)]
            if bad_input:
                raise bad_input[0] from None
            failed = [e for e in leaves if isinstance(e, FlightError)]
            if not failed:
                raise
            result.error = failed[0]
        except asyncio.CancelledError:
            result.interrupted = True
            raise
        finally:
            _thaw_heap()
            status_task.cancel()
            for b in backends:
                try:
                    await b.close()
                except Exception:  # noqa: BLE001 - closing is best effort
                    pass
        return result


_frozen_flights = 0  # flights running in this process; the heap thaws when the last one ends


def _freeze_heap() -> None:
    global _frozen_flights
    if _frozen_flights == 0:
        gc.collect()
        gc.freeze()
    _frozen_flights += 1


def _thaw_heap() -> None:
    global _frozen_flights
    _frozen_flights -= 1
    if _frozen_flights == 0:
        gc.unfreeze()


def _leaves(group: BaseExceptionGroup) -> list[BaseException]:
    out: list[BaseException] = []
    for exc in group.exceptions:
        out.extend(_leaves(exc) if isinstance(exc, BaseExceptionGroup) else [exc])
    return out
