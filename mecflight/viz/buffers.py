"""The recorder's do-nothing base (no sink) and the row buffers it sends in columns."""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from planner.plan import Plan

from mecflight.viz.sinks import SinkSpec

__all__ = ["Buffer", "buffer_times", "Group", "NullRecorder", "take_points", "UavGroup"]


class NullRecorder:
    """The recorder for "no ``--rerun``": every method does nothing and costs a function call."""

    enabled = False
    url: str | None = None
    sink: SinkSpec | None = None

    def log_plan(self, plan: Plan, *, planned_links: bool = True) -> None:
        pass

    def log_setpoint(self, uav_id: int | str, t_s: float, pos_xyz_m: Sequence[float]) -> None:
        pass

    def log_setpoint_track(self, uav_id: int | str, t_s: np.ndarray, pos_xyz_m: np.ndarray) -> None:
        pass

    def log_flown(self, uav_id: int | str, t_s: float, pos_xyz_m: Sequence[float]) -> None:
        pass

    def log_tracking_error(self, uav_id: int | str, t_s: float, err_m: float) -> None:
        pass

    def log_link(self, user: int, uav_id: int | str | None, t_s: float) -> None:
        pass

    def log_queue(self, uav_id: int | str, t_s: float, length: float) -> None:
        pass

    def log_metric(self, name: str, t_s: float, value: float) -> None:
        pass

    def log_event(self, t_s: float, text: str, level: str = "INFO") -> None:
        pass

    def log_replan(self, effect_s: float, version: int, trigger: str, old_pos_m: np.ndarray, new_pos_m: np.ndarray,
                   first_slot: int, altitude_m: float, **values: Any) -> None:
        pass

    def flush(self) -> None:
        pass

    def wait(self) -> None:
        pass

    def close(self) -> None:
        pass

    def __enter__(self) -> "NullRecorder":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Buffer:
    """Pending rows of one entity: times and a flat list of values."""

    __slots__ = ("path", "t", "v")

    def __init__(self, path: str) -> None:
        self.path = path
        self.t: list[float] = []
        self.v: list[float] = []


class Group:
    """Buffers flushed together on their own schedule; groups are staggered so flushes spread out."""

    __slots__ = ("due", "buffers")

    def __init__(self, due: float, buffers: dict[str, Buffer]) -> None:
        self.due = due
        self.buffers = buffers


class UavGroup(Group):
    """A UAV's live streams, and what the link lines need to follow it."""

    __slots__ = ("uav_id", "setpoint", "flown", "tracking", "queue", "recent", "before", "linked_to_s")

    def __init__(self, uav_id: int | str, due: float) -> None:
        self.uav_id = uav_id
        self.setpoint = Buffer(f"world/uav/{uav_id}/setpoint")
        self.flown = Buffer(f"world/uav/{uav_id}/flown")
        self.tracking = Buffer(f"metrics/tracking_error_m/{uav_id}")
        self.queue = Buffer(f"metrics/queue/{uav_id}")
        super().__init__(due, {})
        self.recent: list[tuple[np.ndarray, np.ndarray]] = []  # flushed positions not yet seen by the links
        self.before: np.ndarray | None = None  # the last position before ``recent``
        self.linked_to_s = -math.inf  # link rows follow this UAV's samples up to here


def buffer_times(buf: Buffer) -> np.ndarray:
    t = np.asarray(buf.t, dtype=float)
    if not np.isfinite(t).all():
        buf.t.clear()
        buf.v.clear()
        raise ValueError(f"{buf.path}: mission times must be finite, got {t[~np.isfinite(t)][0]}")
    return t


def take_points(buf: Buffer) -> tuple[np.ndarray, np.ndarray]:
    """Empty a position buffer into times (K,) and positions (K, 3)."""
    t = buffer_times(buf)
    flat = np.asarray(buf.v, dtype=float)
    buf.t.clear()
    buf.v.clear()
    if flat.size != 3 * t.size:
        raise ValueError(f"{buf.path}: positions must be (x, y, z) triples; got {flat.size} numbers "
                         f"for {t.size} samples")
    return t, flat.reshape(-1, 3)
