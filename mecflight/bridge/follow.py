"""The follow phase's state machine for one vehicle: the link-loss and resume policy as a pure step.

:class:`Follower` is what :class:`~mecflight.bridge.flight.Flight` asks before each timeline setpoint. It
does no IO and reads no clock: :meth:`Follower.step` takes the time (mission seconds) and what was heard from
the vehicle (:class:`Heard`, read off its telemetry) and answers with a :class:`FollowStep` — the events to
log, whether to ask for OFFBOARD/GUIDED again, and whether to go on (:class:`Verdict`). So tests drive it
with plain numbers, and the flight drives it on the mission clock. The policy (docs/design.md §8.1):

* :func:`link_step`: nothing heard for ``link_loss_s`` marks the link *down* (setpoints stream on, on the
  clock); heard again, it is *back*; silent for ``give_up_s`` the vehicle is *lost* (final);
* when the link is up and a HEARTBEAT newer than the last outage shows a hold mode (:data:`HOLD_MODES`, the
  autopilot's own offboard-loss failsafe, e.g. PX4 COM_OF_LOSS_T → Hold) with evidence that the vehicle lost
  us (an outage, a silence, a "failsafe" STATUSTEXT since OFFBOARD was last seen), and not too long ago, the
  bridge asks for OFFBOARD/GUIDED again: the plan resumes at the *current* timeline sample;
* any other mode means an operator took over: the vehicle is left to its autopilot.

Every outage is a :class:`LinkGap` in the vehicle's list (``VehicleRun.link_gaps``).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Sequence

from mecflight.bridge.common import Timeouts

__all__ = ["HOLD_MODES", "FollowStep", "Follower", "Heard", "LinkGap", "LinkState", "LinkWatch", "Verdict", "link_step"]


class LinkState(enum.Enum):
    UP = "up"
    DOWN = "down"  # HEARTBEAT older than link_loss_s: still streaming, waiting for it
    LOST = "lost"  # HEARTBEAT older than give_up_s: given up


@dataclass(frozen=True)
class LinkWatch:
    """The link-loss policy's state for one vehicle (mission-clock seconds)."""

    state: LinkState = LinkState.UP
    last_heard_s: float = math.nan  # when DOWN/LOST: the last message from the vehicle before the outage
    detected_s: float = math.nan  # when the outage was declared
    outage_since_offboard: bool = False  # an outage happened since OFFBOARD/GUIDED was last seen


def link_step(watch: LinkWatch, now_s: float, last_heard_s: float, link_loss_s: float,
              give_up_s: float) -> tuple[LinkWatch, str | None]:
    """One look at the link: ``(new state, transition)`` with transition ``"down"``, ``"back"``, ``"lost"`` or None.

    Pure: the age of the last thing heard from the vehicle (its HEARTBEAT or any other of its messages)
    against ``link_loss_s`` (down / back) and ``give_up_s`` (lost, counted from the last thing heard, never
    shorter than ``link_loss_s``). LOST is final.
    """
    if watch.state is LinkState.LOST:
        return watch, None
    age = now_s - last_heard_s
    if watch.state is LinkState.UP:
        if age > link_loss_s:
            watch = LinkWatch(LinkState.DOWN, last_heard_s, now_s, True)
            if age > max(give_up_s, link_loss_s):
                return LinkWatch(LinkState.LOST, last_heard_s, now_s, True), "lost"
            return watch, "down"
        return watch, None
    if age <= link_loss_s:  # DOWN, and the vehicle spoke again
        return LinkWatch(LinkState.UP, outage_since_offboard=True), "back"
    if now_s - watch.last_heard_s > max(give_up_s, link_loss_s):
        return LinkWatch(LinkState.LOST, watch.last_heard_s, watch.detected_s, True), "lost"
    return watch, None


_UP = LinkWatch()

# Where an autopilot's own failsafe parks a vehicle that lost its offboard stream; the bridge may take it back.
HOLD_MODES = frozenset({"AUTO.LOITER", "POSCTL", "ALTCTL", "LOITER", "BRAKE", "POSHOLD", "ALT_HOLD"})


@dataclass
class LinkGap:
    """One outage of a vehicle's link, mission-clock seconds.

    ``start_s``/``end_s``: the vehicle's silence (its last message before, its first after; ``end_s`` None when
    given up); ``heartbeat_gap_s``: between its HEARTBEATs either side; ``detected_s``: when ``link_loss_s`` ran out.
    """

    start_s: float
    detected_s: float | None  # None: shorter than link_loss_s (seen only because the autopilot's failsafe fired)
    end_s: float | None = None
    heartbeat_gap_s: float | None = None
    mode_on_return: str | None = None
    resumed: bool = False  # OFFBOARD/GUIDED re-entered by the bridge after this gap
    resumed_s: float | None = None
    gave_up: bool = False

    @property
    def duration_s(self) -> float | None:
        return None if self.end_s is None else self.end_s - self.start_s


@dataclass(frozen=True)
class Heard:
    """What one follow step looks at, read off the vehicle's telemetry (mission seconds; sequences read only)."""

    last_message_s: float  # the last message of any kind
    last_heartbeat_s: float
    in_offboard: bool  # the last HEARTBEAT's mode is OFFBOARD (PX4) / GUIDED (ArduPilot)
    mode: str  # the last HEARTBEAT's mode by name (``AUTO.LOITER``, ``LOITER``, …)
    silences: Sequence[tuple[float, float]] = ()  # (last message before, first after) of each silence, oldest first
    statustext: Sequence[tuple[float, int, str]] = ()  # (t_s, severity, text), oldest first
    resuming: bool = False  # an OFFBOARD/GUIDED request the step asked for is still in flight


class Verdict(enum.Enum):
    FOLLOW = "follow"  # send this setpoint
    LOST = "lost"  # given up: stop following, the end action best effort
    LEFT = "left offboard"  # the autopilot left OFFBOARD/GUIDED for another reason: leave it to it


@dataclass(frozen=True)
class FollowStep:
    """One step's answer: ``events`` (step, detail) to log; ``resume``: ask for OFFBOARD/GUIDED again, for
    ``gap`` (None: no gap to credit it to)."""

    verdict: Verdict = Verdict.FOLLOW
    events: tuple[tuple[str, str], ...] = ()
    resume: bool = False
    gap: LinkGap | None = None


class Follower:
    """One vehicle's follow-phase state: its :class:`LinkWatch`, when OFFBOARD was last seen, the open outage.

    ``gaps`` is the vehicle's list of outages, appended to and filled in as they happen; ``what`` names the
    offboard mode in messages ("OFFBOARD" or "GUIDED"); ``start_s`` is when OFFBOARD/GUIDED was entered.
    """

    def __init__(self, timeouts: Timeouts, start_s: float, gaps: list[LinkGap] | None = None,
                 what: str = "OFFBOARD") -> None:
        self.link_loss_s = timeouts.link_loss_s
        self.give_up_s = max(timeouts.give_up_s, timeouts.link_loss_s)
        self.offboard_s = timeouts.offboard_s
        self.what = what
        self.gaps: list[LinkGap] = [] if gaps is None else gaps
        self.watch = LinkWatch()
        self.offboard_seen_s = start_s  # the last HEARTBEAT that said OFFBOARD/GUIDED
        self.resume_requested = False  # a resume was asked for since OFFBOARD was last seen
        self._hb_before = -math.inf  # the last HEARTBEAT before the current outage
        self._fresh_after = -math.inf  # HEARTBEATs from before this (the last outage's end) carry a stale mode
        self._gap_open: LinkGap | None = None  # back, waiting for the first HEARTBEAT to say the mode

    @property
    def down(self) -> bool:
        """The link is down (not lost): the timeline's last sample is held until it is back or given up."""
        return self.watch.state is LinkState.DOWN

    def steady(self, now_s: float, last_message_s: float, last_heartbeat_s: float, in_offboard: bool,
               resuming: bool) -> bool:
        """The common step in one look, without a :class:`Heard`: the link is up and the vehicle heard within
        ``link_loss_s``, no outage waits for its first HEARTBEAT, and the last HEARTBEAT (newer than the last
        outage) says OFFBOARD/GUIDED. Then it does what :meth:`step` does (nothing to log, follow) and answers
        True; otherwise it changes nothing and answers False: ask :meth:`step`."""
        if (self.watch.state is not LinkState.UP or now_s - last_message_s > self.link_loss_s
                or self._gap_open is not None or not last_heartbeat_s >= self._fresh_after or not in_offboard):
            return False
        self.offboard_seen_s = last_heartbeat_s
        self.watch = _UP
        if not resuming:
            self.resume_requested = False
        return True

    def step(self, now_s: float, heard: Heard) -> FollowStep:
        """The policy at mission time ``now_s``, before the setpoint of that time is sent."""
        events: list[tuple[str, str]] = []
        before = self.watch
        self.watch, change = link_step(self.watch, now_s, heard.last_message_s, self.link_loss_s, self.give_up_s)
        silent_s = now_s - heard.last_message_s
        if change in ("down", "lost") and before.state is LinkState.UP:
            self.gaps.append(LinkGap(start_s=self.watch.last_heard_s, detected_s=now_s))
            self._hb_before = heard.last_heartbeat_s
            if change == "down":
                events.append(("link down", f"nothing heard for {silent_s:.1f} s; streaming on, "
                               f"giving up after {self.give_up_s:g} s"))
        if change == "lost":
            self.gaps[-1].gave_up = True
            events.append(("lost", f"nothing heard for {silent_s:.1f} s"))
            return FollowStep(Verdict.LOST, tuple(events))
        if change == "back":
            gap = self.gaps[-1]
            gap.end_s = next((b_s for a_s, b_s in reversed(heard.silences) if a_s <= gap.start_s + 1e-9), now_s)
            self._gap_open, self._fresh_after = gap, gap.end_s
            events.append(("link back", f"silent {gap.duration_s:.1f} s"))
        fresh = heard.last_heartbeat_s >= self._fresh_after  # the mode is only believed from a HEARTBEAT after it
        if self._gap_open is not None and fresh:
            self._gap_open.heartbeat_gap_s = heard.last_heartbeat_s - self._hb_before
            self._gap_open.mode_on_return = heard.mode  # the first HEARTBEAT after the gap
            self._gap_open = None
        if self.watch.state is not LinkState.UP or not fresh:
            return FollowStep(Verdict.FOLLOW, tuple(events))
        if heard.in_offboard:
            self.offboard_seen_s = heard.last_heartbeat_s
            self.watch = LinkWatch()
            if not heard.resuming:
                self.resume_requested = False
            return FollowStep(Verdict.FOLLOW, tuple(events))
        if heard.resuming:
            return FollowStep(Verdict.FOLLOW, tuple(events))
        if not (heard.mode in HOLD_MODES and self._failsafe_evidence(heard)
                and now_s - self.offboard_seen_s <= self.give_up_s + self.offboard_s):
            return FollowStep(Verdict.LEFT, tuple(events))
        gap = self.gaps[-1] if self.gaps and self.gaps[-1].end_s is not None and \
            self.gaps[-1].end_s >= self.offboard_seen_s else None
        silence = next((w for w in reversed(heard.silences) if w[1] > self.offboard_seen_s), None)
        if gap is None and silence is not None:  # shorter than link_loss_s, long enough for the failsafe
            gap = LinkGap(start_s=silence[0], detected_s=None, end_s=silence[1], mode_on_return=heard.mode)
            self.gaps.append(gap)
        if not self.resume_requested:
            events.append(("failsafe", f"autopilot in {heard.mode} after losing the link; asking for {self.what} again"))
        self.resume_requested = True
        return FollowStep(Verdict.FOLLOW, tuple(events), resume=True, gap=gap)

    def _failsafe_evidence(self, heard: Heard) -> bool:
        """Did the vehicle lose us since OFFBOARD was last seen: an outage, a silence, or a failsafe STATUSTEXT?"""
        since_s = self.offboard_seen_s
        return (self.watch.outage_since_offboard or any(b_s > since_s for _, b_s in heard.silences[-8:])
                or any(t >= since_s and "failsafe" in text.lower() for t, _, text in heard.statustext[-8:]))
