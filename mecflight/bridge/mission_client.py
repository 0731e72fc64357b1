"""The ground side of the MAVLink mission protocol: upload, download and verify a mission, fence or rally list.

Upload (mavlink.io, mission protocol): MISSION_COUNT, then the vehicle asks for each item with
MISSION_REQUEST_INT (or the deprecated MISSION_REQUEST) and we answer with MISSION_ITEM_INT, until its
MISSION_ACK. The vehicle re-requests an item it did not get; we resend what we sent last (MISSION_COUNT, or
the last item) when the vehicle says nothing for ``item_timeout_s``, at most ``retries`` times in a row. An
ACK INVALID_SEQUENCE (ArduPilot's answer to an item it did not ask for) leaves the upload going; any other ACK
than ACCEPTED is an error naming the MAV_MISSION_RESULT (the vehicle keeps its old list). When the
last item went out but its ACK never came, the upload is *unconfirmed*: the download decides.

Download: MISSION_REQUEST_LIST → MISSION_COUNT, then MISSION_REQUEST_INT per item (re-requested after
``item_timeout_s``, ``retries`` times), then MISSION_ACK ACCEPTED.

:func:`wire_items` turns :class:`~mecflight.export.MissionItem` s into the (frame, command, params, x, y, z)
rows the messages carry (ArduPilot keeps home as mission item 0, so its missions get home first);
:func:`same_items` compares an upload with its download at the precision the messages have (float32 params,
degE7 positions). Times are mission seconds on the backend's clock.
"""

from __future__ import annotations

import asyncio
import enum
import math
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np

from mecflight.bridge.clock import step_wait_s
from mecflight.bridge.codec import mavlink
from mecflight.bridge.common import FlightError
from mecflight.export import FRAME_GLOBAL, NAV_WAYPOINT, MissionItem
from mecflight.frames import Geodetic

__all__ = ["MISSION_TYPES", "MissionClient", "TransferStats", "UploadStatus", "WireItem", "same_items", "wire_items"]

MISSION_TYPES = {"mission": 0, "fence": 1, "rally": 2}
ITEM_TIMEOUT_S = 1.5  # the protocol's default for the GCS side (PX4 re-requests after 250 ms, ArduPilot after 1 s)
RETRIES = 5
ITEM_FLOOR_WALL_S = 0.5  # an item's wait on a wall clock, at any speed-up (RETRIES of them: 2.5 s); see step_wait_s
_RESULT = {e: v.name.removeprefix("MAV_MISSION_") for e, v in mavlink.enums["MAV_MISSION_RESULT"].items()}
_NON_POSITIONAL_FRAME = 2  # MAV_FRAME_MISSION: params 5-7 are not a position


class UploadStatus(enum.Enum):
    ACCEPTED = "accepted"  # the vehicle ACKed MAV_MISSION_ACCEPTED
    UNCONFIRMED = "unconfirmed"  # every item went out, the ACK did not come back: download to know


@dataclass(frozen=True)
class WireItem:
    """One item as MISSION_ITEM_INT carries it: x/y degE7 for positional frames."""

    frame: int
    command: int
    params: tuple[float, float, float, float]
    x: int
    y: int
    z: float


@dataclass
class TransferStats:
    """Counts over one vehicle's transfers: our resends after a silence, the vehicle's repeated requests."""

    resends: int = 0
    repeated_requests: int = 0
    out_of_sequence: int = 0  # the vehicle's MISSION_ACK INVALID_SEQUENCE during an upload (ArduPilot's)
    items_sent: int = 0
    items_received: int = 0


def wire_items(items: Sequence[MissionItem], home: Geodetic | None = None) -> tuple[WireItem, ...]:
    """The items as sent; with ``home`` (ArduPilot missions) home goes first, as item 0, at its AMSL altitude."""
    rows = list(items)
    if home is not None:
        rows.insert(0, MissionItem(NAV_WAYPOINT, FRAME_GLOBAL, lat_deg=home.lat_deg, lon_deg=home.lon_deg,
                                   alt_m=home.alt_m))
    out = []
    for it in rows:
        positional = it.frame != _NON_POSITIONAL_FRAME
        x, y = (int(round(it.lat_deg * 1e7)), int(round(it.lon_deg * 1e7))) if positional else (0, 0)
        out.append(WireItem(int(it.frame), int(it.command), (float(it.param1), float(it.param2), float(it.param3),
                                                               float(it.param4)), x, y, float(it.alt_m)))
    return tuple(out)


def _f32(x: float) -> float:
    return float(np.float32(x))


def same_items(sent: Sequence[WireItem], got: Sequence[WireItem]) -> str | None:
    """None when ``got`` is ``sent`` at the messages' precision, else what differs first."""
    if len(sent) != len(got):
        return f"{len(got)} items on the vehicle, {len(sent)} uploaded"
    for k, (a, b) in enumerate(zip(sent, got)):
        if (a.frame, a.command, a.x, a.y) != (b.frame, b.command, b.x, b.y):
            return f"item {k}: uploaded command {a.command} frame {a.frame} at ({a.x}, {a.y}), " \
                   f"vehicle has command {b.command} frame {b.frame} at ({b.x}, {b.y})"
        for name, u, v in (*((f"param{i + 1}", p, q) for i, (p, q) in enumerate(zip(a.params, b.params))),
                           ("z", a.z, b.z)):
            if not (math.isnan(_f32(u)) and math.isnan(v)) and _f32(u) != _f32(v):
                return f"item {k}: {name} uploaded {u!r}, vehicle has {v!r}"
    return None


class MissionClient:
    """One vehicle's mission transfers over a backend's :class:`~mecflight.bridge.link.MavlinkLink`.

    ``target`` is the vehicle's (sysid, compid); ``clock`` the mission clock (timeouts in mission seconds).
    """

    def __init__(self, name: str, link, clock, target: tuple[int, int], item_timeout_s: float = ITEM_TIMEOUT_S,
                 retries: int = RETRIES, statustext: Callable[[], str | None] = lambda: None) -> None:
        self.name, self.link, self.clock, self.target, self._statustext = name, link, clock, target, statustext
        self.item_timeout_s, self.retries = item_timeout_s, max(1, retries)
        self.stats = TransferStats()

    def _from_vehicle(self, msg: Any) -> bool:
        return msg.get_srcSystem() == self.target[0]

    async def _next(self, pred, step: str) -> Any | None:
        """The next message ``pred`` accepts within the item timeout, or None."""
        fut = self.link.waiter(lambda m: self._from_vehicle(m) and pred(m))
        try:
            return await asyncio.wait_for(fut, self.clock.wall_s(step_wait_s(self.clock, self.item_timeout_s, ITEM_FLOOR_WALL_S)))
        except asyncio.TimeoutError:
            return None

    def _item_msg(self, seq: int, it: WireItem, kind: int):
        sysid, compid = self.target
        return mavlink.MAVLink_mission_item_int_message(sysid, compid, seq, it.frame, it.command, 0, 1, *it.params,
                                                        it.x, it.y, it.z, kind)

    async def upload(self, items: Sequence[WireItem], kind: int, step: str = "upload") -> UploadStatus:
        """Upload ``items`` as list type ``kind`` (0 mission, 1 fence, 2 rally); raises FlightError on refusal."""
        sysid, compid = self.target
        what = _kind_name(kind)
        last: Any = mavlink.MAVLink_mission_count_message(sysid, compid, len(items), kind)
        self.link.send(last)
        answered: set[int] = set()
        silent = 0
        while True:
            msg = await self._next(lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")
                                   and getattr(m, "mission_type", 0) == kind, step)
            if msg is None:
                silent += 1
                if silent > self.retries:
                    if len(items) and len(answered) == len(items):
                        return UploadStatus.UNCONFIRMED
                    raise FlightError(self.name, step, f"{what}: the vehicle stopped answering after "
                                      f"{len(answered)} of {len(items)} items ({self.retries} resends, "
                                      f"{self.item_timeout_s:g} s each)")
                self.stats.resends += 1
                self.link.send(last)
                continue
            silent = 0
            if msg.get_type() == "MISSION_ACK":
                if msg.type == mavlink.MAV_MISSION_ACCEPTED:
                    return UploadStatus.ACCEPTED
                if msg.type == mavlink.MAV_MISSION_INVALID_SEQUENCE:
                    # ArduPilot's answer to an item it did not ask for (our resend of one that arrived, a
                    # duplicate): its session goes on, waiting for the item it asked for
                    self.stats.out_of_sequence += 1
                    continue
                text = self._statustext()
                raise FlightError(self.name, step, f"{what} refused: {_RESULT.get(msg.type, msg.type)}"
                                  + (f" ({text})" if text else ""))
            seq = int(msg.seq)
            if not 0 <= seq < len(items):
                raise FlightError(self.name, step, f"{what}: the vehicle asked for item {seq} of {len(items)}")
            if seq in answered:
                self.stats.repeated_requests += 1
            answered.add(seq)
            last = self._item_msg(seq, items[seq], kind)
            self.link.send(last)
            self.stats.items_sent += 1

    async def download(self, kind: int, step: str = "verify") -> tuple[WireItem, ...]:
        """The vehicle's list of type ``kind``."""
        sysid, compid = self.target
        what = _kind_name(kind)
        count_msg = None
        for _ in range(self.retries + 1):
            self.link.send(mavlink.MAVLink_mission_request_list_message(sysid, compid, kind))
            count_msg = await self._next(lambda m: m.get_type() == "MISSION_COUNT"
                                         and getattr(m, "mission_type", 0) == kind, step)
            if count_msg is not None:
                break
            self.stats.resends += 1
        if count_msg is None:
            raise FlightError(self.name, step, f"{what}: no MISSION_COUNT after {self.retries + 1} requests")
        out: list[WireItem] = []
        for seq in range(count_msg.count):
            got = None
            for _ in range(self.retries + 1):
                self.link.send(mavlink.MAVLink_mission_request_int_message(sysid, compid, seq, kind))
                got = await self._next(lambda m, s=seq: m.get_type() in ("MISSION_ITEM_INT", "MISSION_ACK")
                                       and getattr(m, "mission_type", 0) == kind
                                       and (m.get_type() == "MISSION_ACK" or m.seq == s), step)
                if got is not None:
                    break
                self.stats.resends += 1
            if got is None:
                raise FlightError(self.name, step, f"{what}: no item {seq} after {self.retries + 1} requests")
            if got.get_type() == "MISSION_ACK":
                raise FlightError(self.name, step, f"{what} download refused at item {seq}: "
                                  f"{_RESULT.get(got.type, got.type)}")
            out.append(WireItem(got.frame, got.command, (got.param1, got.param2, got.param3, got.param4),
                                got.x, got.y, got.z))
            self.stats.items_received += 1
        self.link.send(mavlink.MAVLink_mission_ack_message(sysid, compid, mavlink.MAV_MISSION_ACCEPTED, kind))
        return tuple(out)

    async def upload_verified(self, items: Sequence[WireItem], kind: int) -> UploadStatus:
        """Upload, then download and compare; FlightError when the vehicle's list is not what was sent."""
        status = await self.upload(items, kind)
        got = await self.download(kind)
        diff = same_items(items, got)
        if diff is not None:
            raise FlightError(self.name, "verify", f"{_kind_name(kind)} on the vehicle differs: {diff}")
        return status


def _kind_name(kind: int) -> str:
    return {0: "mission", 1: "fence", 2: "rally points"}.get(kind, f"list type {kind}")
