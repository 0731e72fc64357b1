"""Fly a plan on a fleet: one asyncio task per vehicle, on one mission clock.

Each vehicle task runs docs/design.md §8's sequence; two rendezvous tie them together:

1. heartbeat → stream rates → clock check (the vehicle's time_boot_ms must run
   at ``speedup`` × wall, or the run is refused) → home;
2. *all homes in*: the fleet's setpoints are generated from the measured homes
   (pure, milliseconds) and mapped into each vehicle's LOCAL_NED;
3. arm → take-off → stream the first setpoint for ≥ ``prime_s`` → OFFBOARD (PX4)
   or GUIDED (ArduPilot);
4. *all in offboard*: the timeline's t = 0 is fixed for every vehicle;
5. follow: setpoint k is sent at t0 + k / rate, under the link-loss policy
   (:class:`~mecflight.bridge.follow.Follower`, a pure step on the mission clock's time, built on
   :func:`link_step`): a HEARTBEAT older than ``link_loss_s`` marks the link
   *down* — setpoints keep streaming, on the clock; when HEARTBEATs return and
   the autopilot fell back to a hold mode (its own offboard-loss failsafe,
   e.g. PX4 COM_OF_LOSS_T → Hold), the bridge asks for OFFBOARD/GUIDED again
   while it streams, so the plan resumes at the *current* timeline sample, not
   where the vehicle stopped; a HEARTBEAT older than ``give_up_s`` gives the
   vehicle up (``lost``, the observer re-routes its work, the end action is
   commanded best effort) while the others fly on. Each outage is recorded in
   ``VehicleRun.link_gaps``. A vehicle that leaves OFFBOARD/GUIDED for any
   other reason (an operator took over) is left to its autopilot;
   6. RTL or land, and wait until it is down.

Failure of any step in any vehicle cancels the others; cancellation commands
the end action on every vehicle that armed before the task exits. After
:meth:`Flight.interrupt` (``fly`` calls it on SIGINT, SIGTERM or SIGHUP) the
cancellation also waits, bounded by the landing timeout, until each of those
vehicles is down; :meth:`Flight.skip_landing_wait` (a second signal) stops
waiting. The result keeps everything recorded so far.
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

from mecflight.bridge.clock import step_wait_s
from mecflight.bridge.common import FlightError, Timeouts, VehicleBackend, VehicleInfo, mode_name
from mecflight.bridge.follow import Heard, LinkGap, LinkState, LinkWatch, link_step
from mecflight.bridge.stream import Metronome, SetpointStream
from mecflight.frames import Geodetic, VehicleFrame
from mecflight.setpoints import TAKEOFF_ALT_M, Phase, Setpoints, generate_setpoints

__all__ = ["Flight", "FlightConfig", "FlightResult", "LinkGap", "LinkState", "LinkWatch", "ProgressEvent", "VehicleRun",
           "fly_fleet", "link_step"]

DEFAULT_RATES_HZ = {
    "LOCAL_POSITION_NED": 20.0,
    "GLOBAL_POSITION_INT": 5.0,
    "BATTERY_STATUS": 2.0,
    "EXTENDED_SYS_STATE": 2.0,
    "ATTITUDE": 5.0,
    # Streams the bridge only logs: at 1 Hz the tlog keeps the sensor health, the GPS fix and the HUD for a
    # look after the flight, and the link carries 12 frames a second fewer than at PX4's onboard defaults (5 Hz
    # each), of some 50.
    "SYS_STATUS": 1.0,
    "GPS_RAW_INT": 1.0,
    "VFR_HUD": 1.0,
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
    mode: str = "offboard"  # or "mission": fly an uploaded MAVLink mission (mecflight.bridge.mission_mode)
    zones: tuple = ()  # mission mode: no-fly zones (mecflight.export.ExclusionZone) for the geofence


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
    sample: int = -1  # index of the last timeline sample sent (a resumed stream starts late)
    lost: bool = False
    landed: bool = False
    left_offboard: str | None = None
    link_gaps: list[LinkGap] = field(default_factory=list)
    resumes: int = 0  # times OFFBOARD/GUIDED was re-entered after the autopilot's failsafe
    error: str | None = None
    ned: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # (n_sample, 3) pos, vel, acc in LOCAL_NED
    mission: object | None = None  # mission mode: its mecflight.bridge.mission_mode.MissionRun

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


def clock_rate(rows: np.ndarray, speedup: float) -> float:
    """Vehicle seconds per wall second from (arrival wall s, vehicle s) rows (n ≥ 2, 2).

    A message never arrives before it is sent, so the rows of least delay lie on the true line: the slope
    between the least-delayed row of each half. A least-squares fit over all rows is pulled by bursts (on a
    loaded machine the SITL's physics stalls, then catches up, and its messages arrive together), which read
    as 13-22x on vehicles running at x10."""
    half = len(rows) // 2
    delay = rows[:, 0] - rows[:, 1] / speedup  # arrival minus send, up to a constant, at the expected rate
    i = int(np.argmin(delay[:half]))
    j = half + int(np.argmin(delay[half:]))
    span = rows[j, 0] - rows[i, 0]
    if span <= 0:
        return float(np.polyfit(rows[:, 0] - rows[0, 0], rows[:, 1], 1)[0])
    return float((rows[j, 1] - rows[i, 1]) / span)


async def check_clock(run: VehicleRun, clock, config: FlightConfig) -> float:
    """The vehicle's time_boot_ms rate in mission seconds per wall second; refuse a mismatch with --speedup.

    A mismatch is measured again over a window three times as long (the first one's samples included) before it is
    refused: on a loaded machine the SITL's physics stalls and catches up, and one wall second has read 14x on a
    vehicle at x10. A vehicle that really runs at another rate reads the same again."""
    tel = run.telemetry
    n0 = len(tel.clock)
    k = config.speedup
    for window_s in (config.clock_check_wall_s, 3.0 * config.clock_check_wall_s):
        await asyncio.sleep(window_s)
        rows = np.asarray(tel.clock[n0:], dtype=float).reshape(-1, 2)
        if len(rows) < 5 or rows[-1, 0] - rows[0, 0] < 0.5 * config.clock_check_wall_s:
            raise FlightError(run.name, "clock", f"too few time-stamped messages ({len(rows)}) in "
                              f"{config.clock_check_wall_s:g} s wall to check the vehicle's clock")
        rate = clock_rate(rows, k)
        if abs(rate / k - 1.0) <= config.speedup_tolerance:
            return rate
    raise InputError("speedup", f"{k:g}", f"{run.name}'s clock (time_boot_ms) runs at {rate:.3g}x wall time; "
                     f"pass --speedup {rate:.3g} or start the vehicles at {k:g}x")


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
            raise InputError("connect", "", f"the plan has {n} UAVs but {len(backends)} vehicles were given")
        self.plan, self.backends, self.clock, self.config, self.progress = plan, backends, clock, config, progress
        self.observer = observer or FlightObserver()
        self.say: Callable[[ProgressEvent], None] = progress or (lambda event: None)
        self.origin = Geodetic.from_origin(plan.scenario.origin)
        self.result = FlightResult(plan, config, [VehicleRun(i, b.name, b) for i, b in enumerate(backends)])
        self._land_on_cancel = False
        self._landing_waits: set[asyncio.Task] = set()
        self._metronome: Metronome | None = None
        self.missions = ()
        if config.mode == "mission":  # made (and refused: zones, items) before any vehicle is touched
            from mecflight.bridge.mission_mode import check_missions
            from mecflight.export import flight_missions

            self.missions = flight_missions(plan, config.zones)
            check_missions(self.missions)
        elif config.mode != "offboard":
            raise InputError("mode", config.mode, "must be offboard or mission")

    def interrupt(self) -> None:
        """An operator's stop: the cancellation that follows lands every armed vehicle and waits until it is down
        (RTL: until it is home and down), instead of only commanding the end action."""
        self.result.interrupted = True
        self._land_on_cancel = True

    def skip_landing_wait(self) -> None:
        """Stop waiting for the vehicles to land (they keep the end action they were given)."""
        self._land_on_cancel = False
        for task in list(self._landing_waits):
            task.cancel()

    # --- the fleet ------------------------------------------------------------------------------------------
    async def run(self) -> FlightResult:
        result, backends = self.result, self.backends
        for b in backends:
            await b.open()
        # Everything alive now (imports, the plan, numpy, the dialect tables) goes to the permanent generation, so a
        # full collection during the flight walks only what the flight allocated: measured, a gen-2 pass over an
        # unfrozen heap holding the planner's imports stalls the loop for ~70 ms, all setpoint streams at once.
        _freeze_heap(getattr(self.clock, "kind", "wall") == "virtual")
        n = len(result.vehicles)
        self._home_gate = _Rendezvous(n, self._make_setpoints)
        self._offboard_gate = _Rendezvous(n, self._fix_t0)
        if self.config.mode == "mission":
            from mecflight.bridge.mission_mode import fix_slot0

            self._start_gate = _Rendezvous(n, lambda _: fix_slot0(self))
        status_task = asyncio.create_task(self._status(), name="fleet-status")
        try:
            async with asyncio.TaskGroup() as group:
                for run in result.vehicles:
                    group.create_task(self._fly_one(run), name=f"{run.name}-flight")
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

    def _fly_one(self, run: VehicleRun):
        """One vehicle's sequence (a coroutine): offboard, or the mission (``fly --resume`` overrides it)."""
        if self.config.mode == "mission":
            from mecflight.bridge.mission_mode import fly_mission_vehicle

            return fly_mission_vehicle(self, run)
        return self._vehicle(run)

    def _timeline_t(self) -> float:
        t0 = self.result.t0_s
        return math.nan if t0 is None else self.clock.now() - t0

    def _event(self, run: VehicleRun | None, step: str, detail: str = "", set_step: bool = True) -> None:
        now = self.clock.now()
        if run is not None:
            if set_step:
                run.step = step
            run.telemetry.events.append((now, step + (f": {detail}" if detail else "")))
        self.say(ProgressEvent(self._timeline_t(), run.name if run else None, step, detail))
        self.observer.on_event(run, step, detail, now)

    def _make_setpoints(self, frames: list[VehicleFrame]) -> Setpoints:
        """All homes in: the fleet's setpoints from the measured homes, mapped into each vehicle's LOCAL_NED."""
        config = self.config
        homes = np.array([f.home_area_m for f in frames])
        start = np.column_stack([homes[:, :2], homes[:, 2] + config.takeoff_alt_m])
        sp = generate_setpoints(self.plan, start_pos_m=start, rate_hz=config.setpoint_rate_hz,
                                takeoff_alt_m=config.takeoff_alt_m)
        self.result.setpoints = sp
        for run, frame in zip(self.result.vehicles, frames):
            i = run.index
            run.ned = (frame.to_local_ned(sp.pos_m[i]), frame.vector_to_ned(sp.vel_m_s[i]), frame.vector_to_ned(sp.acc_m_s2[i]))
        return sp

    def _fix_t0(self, _: list) -> float:
        """All in offboard: the timeline's t = 0, two samples from now, for every vehicle."""
        result = self.result
        t0 = self.clock.now() + 2.0 / result.setpoints.rate_hz
        result.t0_s = t0
        self.observer.on_timeline(t0, result.setpoints, result.vehicles)
        return t0

    # --- one vehicle -----------------------------------------------------------------------------------------
    async def connect_vehicle(self, run: VehicleRun) -> Geodetic:
        """Heartbeat, stream rates, the clock check and home: what every flight mode does first. Sets
        ``run.frame``; returns the vehicle's home."""
        b, config, timeouts = run.backend, self.config, self.config.timeouts
        self._event(run, "heartbeat")
        run.info = await b.connect(timeouts.heartbeat_s)
        self._event(run, "connected", f"sysid {run.info.sysid}, {run.info.autopilot.value}")
        run.step = "stream rates"
        await b.set_streams(config.stream_rates_hz, timeouts.streams_s)
        run.step = "clock"
        run.clock_rate = await check_clock(run, self.clock, config)
        run.step = "home"
        home, home_local = await b.request_home(timeouts.home_s)
        run.frame = VehicleFrame.from_home(self.origin, home, home_local)
        return home

    async def _vehicle(self, run: VehicleRun) -> None:
        b, clock, config, timeouts = run.backend, self.clock, self.config, self.config.timeouts
        event = self._event
        try:
            home = await self.connect_vehicle(run)
            x, y, _ = run.frame.home_area_m
            event(run, "home", f"({x:.1f}, {y:.1f}) m in the area")
            sp = await self._home_gate.arrive(run.index, run.frame)
            run.step = "arm"
            run.armed_once = True  # from here on, leaving means landing
            await b.arm(timeouts.arm_s)
            event(run, "armed")
            run.step = "takeoff"
            await b.takeoff(config.takeoff_alt_m, home, self.plan.scenario.flight.takeoff_timeout_s)
            event(run, "airborne", f"{config.takeoff_alt_m:g} m")
            run.step = "offboard"
            started = asyncio.get_running_loop().create_future()
            primer = asyncio.create_task(self._prime(run, sp, started), name=f"{run.name}-prime")
            try:
                await clock.sleep_until(await started + config.prime_s)
                await b.start_offboard(timeouts.offboard_s)
                event(run, "offboard")
                t0 = await self._offboard_gate.arrive(run.index)
                await primer
            finally:
                primer.cancel()
            run.step = "follow"
            await self._follow(run, sp, t0)
            await self.end_timeline(run, sp, t0)
        except BaseException as exc:
            await self.land_on_abort(run, exc)
            raise

    async def end_timeline(self, run: VehicleRun, sp: Setpoints, t0: float) -> None:
        """After following the timeline: the end action and the wait until the vehicle is down; a vehicle given
        up on the way is commanded until the timeline's end instead (:meth:`_end_when_heard`)."""
        if run.lost:
            await self._end_when_heard(run, until_s=t0 + sp.t_s[-1])
            return
        action, command_s = self.config.end_action, self.config.timeouts.command_s
        self._event(run, action)
        await run.backend.end(action, command_s * 2)
        await run.backend.wait_landed(self._land_timeout(run), self.clock)
        run.landed = True
        self._event(run, "landed")

    async def land_on_abort(self, run: VehicleRun, exc: BaseException) -> None:
        """What leaving a vehicle's sequence by ``exc`` does (the caller re-raises): a failed step is recorded,
        and a vehicle that was armed gets the end action, waited for on an interrupt (:meth:`_end_safely`)."""
        if isinstance(exc, FlightError):
            run.error = str(exc)
        if run.armed_once and not run.landed:
            wait = self._land_on_cancel and isinstance(exc, asyncio.CancelledError)
            await asyncio.shield(self._end_safely(run, wait_landed=wait))

    async def _prime(self, run: VehicleRun, sp: Setpoints, started: asyncio.Future) -> None:
        """Stream the first setpoint until the timeline starts; ``started`` gets the first send's time."""
        clock = self.clock
        pos, vel, acc = run.ned
        period = 1.0 / sp.rate_hz
        t = clock.now()
        while self.result.t0_s is None or t < self.result.t0_s - 0.5 * period:
            await run.backend.send_setpoint(t, -1, pos[0], vel[0], acc[0])
            if not started.done():
                started.set_result(clock.now())
            run.prime_count += 1
            t += period
            await clock.sleep_until(t)

    def _heard(self, run: VehicleRun, resume_task: asyncio.Task | None) -> Heard:
        tel = run.telemetry
        return Heard(last_message_s=tel.last_message_t, last_heartbeat_s=tel.last_heartbeat_t,
                     in_offboard=run.backend.in_offboard(),
                     mode=mode_name(run.info.autopilot if run.info else None, tel.custom_mode),
                     silences=tel.silences, statustext=tel.statustext,
                     resuming=resume_task is not None and not resume_task.done())

    async def _follow(self, run: VehicleRun, sp: Setpoints, t0: float, k0: int = 0) -> None:
        """Stream the timeline from sample ``k0`` (``fly --resume`` joins late); before each setpoint the
        :class:`Follower` applies the link-loss policy (:class:`~mecflight.bridge.stream.SetpointStream`). In
        virtual time the fleet's streams step together (:class:`~mecflight.bridge.stream.Metronome`)."""
        clock, b = self.clock, run.backend
        stream = SetpointStream(self, run, sp, t0, k0)
        send_now = getattr(b, "send_setpoint_now", None)
        try:
            if send_now is not None and callable(getattr(clock, "call_at", None)) and not stream.tail():
                if self._metronome is None:
                    self._metronome = Metronome(clock)
                fast = stream.timeline_sender()  # the same frames, packed for the whole timeline at once
                # until it stops or only its tail is left
                await self._metronome.join(stream, *((fast, stream.index) if fast is not None else (send_now,)))
            while stream.more():  # past the timeline's end: hold its last sample
                await clock.sleep_until(stream.due_s())
                if not stream.check():
                    return
                await b.send_setpoint(*stream.setpoint())
                stream.advance()
        finally:
            stream.close()

    def _land_timeout(self, run: VehicleRun) -> float:
        timeouts = self.config.timeouts
        if timeouts.land_s is not None:
            return timeouts.land_s
        extra = 0.0
        if self.config.end_action == "rtl" and run.ned is not None:
            extra = float(np.linalg.norm(run.ned[0][-1, :2] - run.frame.home_local_ned_m[:2])) / 5.0
        return 60.0 + 2.0 * self.plan.scenario.uav.altitude_m + extra

    async def _end_when_heard(self, run: VehicleRun, until_s: float) -> None:
        """A given-up vehicle: its work is re-routed, but the vehicle still needs to come down. Command the end
        action until it is accepted (the link may return a moment after the give-up: a blackout a little longer
        than ``give_up_s``), retrying until the timeline's end (``until_s``, mission s); once accepted, wait
        until it is down, bounded by the landing timeout."""
        action, command_s, clock = self.config.end_action, self.config.timeouts.command_s, self.clock
        while True:
            try:
                await asyncio.wait_for(run.backend.end(action, command_s), clock.wall_s(step_wait_s(clock, command_s)) + 1.0)
                break
            except (FlightError, asyncio.TimeoutError, OSError) as exc:
                if clock.now() >= until_s:
                    self._event(run, action, f"could not command after the give-up: {exc}")
                    return
                await clock.sleep_until(min(until_s, clock.now() + command_s))
        self._event(run, action, "commanded after the give-up")
        try:
            await run.backend.wait_landed(self._land_timeout(run), clock)
            run.landed = True
            self._event(run, "landed", "after the give-up")
        except (FlightError, OSError) as exc:
            self._event(run, "landing", f"not confirmed after the give-up: {exc}")

    async def _end_safely(self, run: VehicleRun, wait_landed: bool = False) -> None:
        """Best effort on the way out: command the end action, bounded; with ``wait_landed`` (an interrupt) then
        wait until the vehicle is down, bounded by the landing timeout or cut short by :meth:`skip_landing_wait`."""
        action, command_s = self.config.end_action, self.config.timeouts.command_s
        try:
            await asyncio.wait_for(run.backend.end(action, command_s),
                                   self.clock.wall_s(step_wait_s(self.clock, command_s)) + 1.0)
            self._event(run, action, "commanded on abort")
        except (FlightError, asyncio.TimeoutError, OSError) as exc:
            self._event(run, action, f"could not command on abort: {exc}")
            return
        if not (wait_landed and self._land_on_cancel):
            return
        waiting = asyncio.create_task(run.backend.wait_landed(self._land_timeout(run), self.clock),
                                      name=f"{run.name}-landing")
        self._landing_waits.add(waiting)
        try:
            await waiting
            run.landed = True
            self._event(run, "landed", "after the interrupt")
        except asyncio.CancelledError:
            if asyncio.current_task().cancelling():
                raise  # this task itself is being cancelled, not just the wait
            self._event(run, "landing", "not waited for (second signal)")
        except (FlightError, OSError) as exc:
            self._event(run, "landing", f"not confirmed: {exc}")
        finally:
            self._landing_waits.discard(waiting)

    async def _status(self) -> None:
        """A fleet status line every ``progress_interval_s`` (at least 1 s wall)."""
        result = self.result
        interval = max(1.0, self.clock.wall_s(self.config.progress_interval_s))
        while True:
            await asyncio.sleep(interval)
            parts = []
            for run in result.vehicles:
                detail = run.step
                if run.step == "follow" and result.setpoints is not None and run.sample >= 0:
                    k = run.sample
                    ph = Phase(result.setpoints.phase[run.index, k]).name.lower()
                    tk = result.setpoints.t_s[k]
                    if ph == "mission":
                        ph = f"slot {result.setpoints.slot_at(tk)}"
                    err = ""
                    if run.telemetry.local:
                        flown = run.telemetry.local[-1].ned_m
                        err = f", {np.linalg.norm(flown[:2] - run.ned[0][k, :2]):.1f} m off"
                    detail = f"{ph}{err}"
                parts.append(f"{run.name} {detail}")
            self.say(ProgressEvent(self._timeline_t(), None, "status", " | ".join(parts)))


_frozen_flights = 0  # flights running in this process; the heap thaws when the last one ends
_thresholds: tuple[int, ...] | None = None  # the collector's thresholds before a virtual flight raised gen 0's and gen 1's
_we_froze = False  # the first flight froze the heap (it was not frozen already)

# The collector's gen-0 and gen-1 thresholds in virtual time. Each young collection walks the few thousand young
# objects alive at that moment (telemetry records, the SITL's states, handles); most of what a datagram allocates
# is gone again within ten thousand allocations, so a collection per ten thousand walks far fewer, and gen 1 (and
# so the full passes over the flight's telemetry) runs a fifth as often. Measured on a 100-vehicle virtual flight:
# the collector's time 6.0 s -> 1.2 s, i.e. from ~10 % of its CPU to ~2 %. A pause stays a few ms, and no wall
# time passes.
VIRTUAL_GC_THRESHOLDS = (10_000, 50)


def _freeze_heap(virtual: bool = False) -> None:
    global _frozen_flights, _thresholds, _we_froze
    if _frozen_flights == 0:
        # A host that froze its own heap (a test session, an application embedding flights) keeps it frozen: the
        # flight neither walks it in a full collection nor unfreezes it at its end.
        _we_froze = gc.get_freeze_count() == 0
        if _we_froze:
            gc.collect()
            gc.freeze()
    if virtual and _thresholds is None:
        _thresholds = gc.get_threshold()
        gc.set_threshold(*(max(v, t) for v, t in zip(VIRTUAL_GC_THRESHOLDS, _thresholds)),
                         *_thresholds[len(VIRTUAL_GC_THRESHOLDS):])
    _frozen_flights += 1


def _thaw_heap() -> None:
    global _frozen_flights, _thresholds
    _frozen_flights -= 1
    if _frozen_flights == 0:
        if _we_froze:
            gc.unfreeze()
        if _thresholds is not None:
            gc.set_threshold(*_thresholds)
            _thresholds = None


def _leaves(group: BaseExceptionGroup) -> list[BaseException]:
    out: list[BaseException] = []
    for exc in group.exceptions:
        out.extend(_leaves(exc) if isinstance(exc, BaseExceptionGroup) else [exc])
    return out
