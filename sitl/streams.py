"""The telemetry a vehicle streams by default, per link (message id → Hz of sim time), and the links' schedules.

``sitl.vehicle`` builds the messages; the rates live here so they can be read
(benchmarks, docs) without the vehicle.
"""

from __future__ import annotations

import numpy as np

from .codec import mavlink as M

__all__ = ["API_RATES_HZ", "COLUMN", "GCS_RATES_HZ", "STREAMABLE", "StreamTable"]

# Default stream rates (Hz of sim time), after PX4's "onboard" (API link) and
# "normal" (GCS link) mavlink modes, trimmed. SET_MESSAGE_INTERVAL changes
# them per link. The effective maximum is the physics rate.
API_RATES_HZ: dict[int, float] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 5.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 20.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 20.0,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
    M.MAVLINK_MSG_ID_VFR_HUD: 5.0,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
}
GCS_RATES_HZ: dict[int, float] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 1.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 15.0,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
    M.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
}

STREAMABLE: tuple[int, ...] = (*API_RATES_HZ, M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, M.MAVLINK_MSG_ID_SYSTEM_TIME,
                               M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
"""Every message a link can stream (SET_MESSAGE_INTERVAL), in the order a link sends those due at one step."""
COLUMN: dict[int, int] = {msgid: j for j, msgid in enumerate(STREAMABLE)}


class StreamTable:
    """The stream schedules of ``n_links`` links: per (link, :data:`STREAMABLE` message) the interval and the next
    due time, in sim seconds (both inf where the link does not stream it).

    A fleet keeps one table for all its links, so finding a step's due streams is one comparison, not a loop over
    every link's streams (that loop cost more than the telemetry of most steps); a link on its own has a
    one-row table of its own (:class:`sitl.link.Link`)."""

    def __init__(self, n_links: int) -> None:
        self.interval_s = np.full((n_links, len(STREAMABLE)), np.inf)
        self.next_s = np.full((n_links, len(STREAMABLE)), np.inf)
        self._soonest_s = -np.inf  # no row's next due time is before this

    def set(self, row: int, column: int, interval_s: float, next_s: float) -> None:
        self.interval_s[row, column] = interval_s
        self.next_s[row, column] = next_s
        self._soonest_s = min(self._soonest_s, next_s)

    def take_row(self, row: int, other: "StreamTable", other_row: int) -> None:
        """Row ``row`` becomes a copy of ``other``'s row ``other_row``."""
        self.interval_s[row] = other.interval_s[other_row]
        self.next_s[row] = other.next_s[other_row]
        self._soonest_s = -np.inf  # found again by the next due()

    def due(self, t_s: float) -> tuple[list[int], list[int]]:
        """(rows, columns) of the streams due at ``t_s``, row by row; each is rescheduled one interval on, or one
        interval after ``t_s`` when it fell behind (as PX4's streams do after a stall)."""
        if t_s < self._soonest_s:
            return [], []
        nxt = self.next_s
        r, c = np.nonzero(nxt <= t_s)
        if len(r):
            interval = self.interval_s[r, c]
            later = nxt[r, c] + interval
            nxt[r, c] = np.where(later <= t_s, t_s + interval, later)
        self._soonest_s = nxt.min() if nxt.size else np.inf  # a fleet not started has no links
        return r.tolist(), c.tolist()
