"""The follow phase's setpoint stream of one vehicle, and the metronome that steps a fleet's in virtual time.

:class:`SetpointStream` is one vehicle's follow loop as synchronous steps: at timeline sample k,
:meth:`~SetpointStream.check` applies the link-loss policy (:class:`~mecflight.bridge.follow.Follower`),
:meth:`~SetpointStream.setpoint` is what to send, :meth:`~SetpointStream.advance` books it. The flight drives
it with one task per vehicle that sleeps on the mission clock until each sample; in virtual time, when the
clock can set a timer at a mission time and the backend sends synchronously, :class:`Metronome` steps every
vehicle's stream from one timer callback per sample instead: the same setpoints at the same mission times,
without a task wake-up per vehicle and sample (~3 µs each: 2 % of a 100-vehicle virtual flight).
"""

from __future__ import annotations

import asyncio
import math
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from mecflight.bridge.common import Autopilot, FlightError
from mecflight.bridge.follow import Follower, LinkGap, Verdict
from mecflight.setpoints import Phase, Setpoints

if TYPE_CHECKING:
    from mecflight.bridge.flight import Flight, VehicleRun

__all__ = ["Metronome", "SetpointStream"]


class SetpointStream:
    """Vehicle ``run``'s timeline from sample ``k0`` (``fly --resume`` joins late), timeline t = 0 at clock ``t0``."""

    def __init__(self, flight: "Flight", run: "VehicleRun", sp: Setpoints, t0: float, k0: int = 0) -> None:
        self.flight, self.run, self.t0, self.k = flight, run, t0, k0
        self.clock, self.backend, self.timeouts = flight.clock, run.backend, flight.config.timeouts
        self._tel, self._now = run.telemetry, flight.clock.now  # the backend's record for good; check's clock
        self._pva = np.hstack(run.ned)  # (n, 9): a setpoint's row as 9 floats in one tolist(), not 9 numpy scalars
        self._t_s, self._rate, self.n = sp.t_s.tolist(), sp.rate_hz, len(sp.t_s)
        self._in_mission = (sp.phase[run.index] == Phase.MISSION).tolist()
        self._slot_at = sp.slot_at
        is_ardupilot = run.info is not None and run.info.autopilot is Autopilot.ARDUPILOT
        self.what = "GUIDED" if is_ardupilot else "OFFBOARD"
        self.follower = Follower(self.timeouts, self.clock.now(), run.link_gaps, self.what)
        # run_due's calls, bound once (a fleet's streams step ~20 times a second each)
        self._steady, self._in_offboard = self.follower.steady, self.backend.in_offboard
        self._on_setpoint = flight.observer.on_setpoint
        self.resume_task: asyncio.Task | None = None
        self._mission_logged = False
        self.stopped = False  # check() ended it: lost, or left offboard

    def more(self) -> bool:
        """Another sample to send: the timeline's, or its last one held while the link is down."""
        return not self.stopped and (self.k < self.n or self.follower.down)

    def tail(self) -> bool:
        """At most the timeline's last sample to go (and what a link down holds after it): the vehicle's own task
        sends those, so it goes on to the end action at once, as a task that streamed all along does."""
        return self.k >= self.n - 1

    def due_s(self) -> float:
        """Clock time of the next sample (past the timeline's end: on at its rate)."""
        k, n, t_s = self.k, self.n, self._t_s
        return self.t0 + (t_s[k] if k < n else t_s[-1] + (k - n + 1) / self._rate)

    def check(self) -> bool:
        """The link-loss policy before this sample; False when the stream ends here (lost, or left offboard)."""
        tel, b, resume_task = self._tel, self.backend, self.resume_task
        resuming = resume_task is not None and not resume_task.done()
        if self.follower.steady(self._now(), tel.last_message_t, tel.last_heartbeat_t, b.in_offboard(), resuming):
            return True
        run, clock = self.run, self.clock
        flight = self.flight
        heard = flight._heard(run, resume_task)  # noqa: SLF001 - the flight's view of the telemetry
        step = self.follower.step(clock.now(), heard)
        for name, detail in step.events:
            flight._event(run, name, detail, set_step=name == "lost")  # noqa: SLF001
        if step.verdict is Verdict.LOST:
            run.lost = self.stopped = True
            return False
        if step.verdict is Verdict.LEFT:
            run.left_offboard = getattr(b, "mode", lambda: heard.mode)()
            self.stopped = True
            flight._event(run, "left offboard", f"autopilot switched to {run.left_offboard}; no longer following")  # noqa: SLF001
            return False
        if step.resume:
            self.resume_task = asyncio.create_task(self._resume(step.gap), name=f"{run.name}-resume")
        return True

    def index(self) -> tuple[int]:
        """The sample :meth:`setpoint` is, as ``(index,)``: the argument of a backend's ``timeline_sender``'s send."""
        return (min(self.k, self.n - 1),)

    def timeline_sender(self) -> Callable[[int], None] | None:
        """The backend's ``send(k)`` of this timeline's samples (its ``timeline_sender``), or None."""
        make = getattr(self.backend, "timeline_sender", None)
        return None if make is None else make(self._t_s, self._pva)

    def setpoint(self) -> tuple[float, int, list[float], list[float], list[float]]:
        """``send_setpoint``'s arguments for this sample: (t, index, pos, vel, acc)."""
        kd = min(self.k, self.n - 1)
        row = self._pva[kd].tolist()
        return self._t_s[kd], kd, row[0:3], row[3:6], row[6:9]

    def advance(self) -> None:
        """This sample was sent."""
        k, run = self.k, self.run
        if k < self.n:
            run.sent += 1
            run.sample = k
            self.flight.observer.on_setpoint(run, k, self._t_s[k])
            if not self._mission_logged and self._in_mission[k]:
                self._log_mission(k)
        self.k = k + 1

    def _log_mission(self, k: int) -> None:
        """The stream's first mission sample: slot 0, or the slot a resumed stream joins at."""
        self._mission_logged = True
        t_s = self._t_s[k]
        self.flight._event(self.run, "mission", f"slot {self._slot_at(t_s)} at t = {t_s:.1f} s", set_step=False)  # noqa: SLF001

    def run_due(self, due_s: float, send: Callable[..., None], args: Callable[[], tuple] | None) -> bool:
        """The samples due by clock time ``due_s``, each :meth:`check` → ``send(*args())`` → :meth:`advance`, as
        :class:`Metronome` steps a stream; True when the stream ends here (stopped, or only its :meth:`tail` is
        left). The same calls in the same order, with the common case (the link up, the vehicle in OFFBOARD, a
        timeline sample) in one pass: a fleet's bridge sends ~20 setpoints a second per vehicle, and in a
        39-vehicle flight's profile the step calls around the send were over a third of the metronome's time. ``args`` None (or :meth:`index`, a backend's
        ``timeline_sender``): ``send(k)`` with the sample's index."""
        n, t_s, t0, tel, run, in_mission = self.n, self._t_s, self.t0, self._tel, self.run, self._in_mission
        now, in_offboard, steady, on_setpoint = self._now, self._in_offboard, self._steady, self._on_setpoint
        by_index = args is None or args == self.index
        while True:
            resume_task = self.resume_task
            if not steady(now(), tel.last_message_t, tel.last_heartbeat_t, in_offboard(),
                          resume_task is not None and not resume_task.done()) and not self.check():
                return True  # check() after steady() said no: steady changed nothing, check asks Follower.step
            k = self.k
            if by_index:
                send(k if k < n else n - 1)
            else:
                send(*args())
            if k < n:  # advance()
                run.sent += 1
                run.sample = k
                on_setpoint(run, k, t_s[k])
                if not self._mission_logged and in_mission[k]:
                    self._log_mission(k)
            self.k = k = k + 1
            if self.stopped or k >= n - 1:  # not more() or tail(): past n - 1 the vehicle's task holds the last
                return True
            if t0 + t_s[k] > due_s:
                return False

    def close(self) -> None:
        if self.resume_task is not None and not self.resume_task.done():
            self.resume_task.cancel()

    async def _resume(self, gap: LinkGap | None) -> None:
        run, flight = self.run, self.flight
        try:
            await self.backend.start_offboard(self.timeouts.offboard_s)
        except FlightError as exc:
            flight._event(run, "resume failed", exc.problem, set_step=False)  # noqa: SLF001
            return
        run.resumes += 1
        now_s = self.clock.now()
        if gap is not None:
            gap.resumed, gap.resumed_s = True, now_s
        flight._event(run, "resumed", f"{self.what} again; the plan goes on at timeline t = {now_s - self.t0:.1f} s",  # noqa: SLF001
                      set_step=False)


class Metronome:
    """Steps the streams that joined it at their samples' times, from one timer per time (virtual time).

    ``clock.call_at(mission_s, callback)`` sets the timer (:class:`~mecflight.bridge.virtual.VirtualMissionClock`).
    Streams due at the same time step in the order they joined; a stream whose next sample is already due
    steps again at once, as a task that did not need to sleep would. The steps run one callback after the timer,
    as a woken task's would, and a stream's tail is left to its vehicle's task: so the order of everything
    in an instant, and the flight, are those of a task per vehicle.
    """

    def __init__(self, clock: Any) -> None:
        self.clock = clock
        # [next due (clock s), stream, send, args, done]: the due is kept, not asked, between the ticks that
        # step the stream (only they move it)
        self._entries: list[list] = []
        self._timer: asyncio.TimerHandle | None = None
        self._due_s = math.inf

    async def join(self, stream: SetpointStream, send: Callable[..., None],
                   args: Callable[[], tuple] | None = None) -> None:
        """``send(*args())`` (default ``args``: ``stream.setpoint``) at each of the stream's samples until it stops
        or reaches its :meth:`~SetpointStream.tail` (the caller streams that); raises what a step raised."""
        done = asyncio.get_running_loop().create_future()
        if args is not None and args == getattr(stream, "index", None) and hasattr(stream, "run_due"):
            args = None  # run_due's send(k)
        elif args is None:
            args = stream.setpoint
        entry = [stream.due_s(), stream, send, args, done]
        self._entries.append(entry)
        self._schedule()
        try:
            await done
        finally:
            if entry in self._entries:  # cancelled: leave the others streaming
                self._entries.remove(entry)

    def _schedule(self) -> None:
        due = min((e[0] for e in self._entries), default=math.inf)
        if self._timer is not None:
            if self._due_s <= due:
                return
            self._timer.cancel()  # a later one (or one that already fired: its tick steps what is due by then)
        self._timer, self._due_s = None, due
        if due < math.inf:
            self._timer = self.clock.call_at(due, self._wake, due)

    def _wake(self, due: float) -> None:
        # One hop, as a sleeping task's wake-up takes: the streams step after the callbacks made ready with this
        # timer (the SITL's physics step of the same instant among them), so each vehicle gets its setpoint after
        # that step, as with a task per vehicle, and a flight is the same either way.
        asyncio.get_running_loop().call_soon(self._tick, due)

    def _tick(self, due: float) -> None:
        if due == self._due_s:
            self._timer, self._due_s = None, math.inf
        ended = []
        for entry in list(self._entries):
            if entry[0] > due:
                continue
            _, stream, send, args, done = entry
            if done.done():
                continue
            try:
                run_due = getattr(stream, "run_due", None)
                ends = run_due(due, send, args) if run_due is not None else _run_due(stream, due, send, args)
                if not ends:
                    entry[0] = stream.due_s()
                    continue
                done.set_result(None)
            except Exception as exc:  # noqa: BLE001 - the vehicle's task raises it, as its own loop would have
                done.set_exception(exc)
            ended.append(entry)
        for entry in ended:
            self._entries.remove(entry)
        self._schedule()


def _run_due(stream: Any, due_s: float, send: Callable[..., None], args: Callable[[], tuple]) -> bool:
    """:meth:`SetpointStream.run_due` for any stream with its step methods (check, advance, more, tail, due_s)."""
    while True:
        if not stream.check():
            return True
        send(*args())
        stream.advance()
        if not stream.more() or stream.tail():
            return True
        if stream.due_s() > due_s:
            return False
