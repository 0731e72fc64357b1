"""Colours, timelines and reserved names shared by everything the recordings show."""

from __future__ import annotations

import zlib

import numpy as np

__all__ = ["AREA_COLOR", "dimmed", "ITERATION_TIMELINE", "lightened", "LOCAL_TASK", "NO_TASK", "RESERVED_METRICS",
           "Rgb", "TIMELINE", "TRAIL_SEGMENT_POINTS", "uav_color", "UAV_COLORS", "USER_IDLE_COLOR",
           "USER_LOCAL_COLOR"]

Rgb = tuple[int, int, int]

# matplotlib's tab10 without its grey, which users use for "local".
UAV_COLORS: tuple[Rgb, ...] = (
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
    (140, 86, 75), (227, 119, 194), (188, 189, 34), (23, 190, 207),
)
USER_LOCAL_COLOR: Rgb = (170, 170, 170)
USER_IDLE_COLOR: Rgb = (90, 90, 90)
AREA_COLOR: Rgb = (200, 200, 200)
RESERVED_METRICS = ("objective", "delay_s", "uav_energy_j", "offloaded_bits")
TIMELINE = "mission_time"
ITERATION_TIMELINE = "iteration"
TRAIL_SEGMENT_POINTS = 400
LOCAL_TASK, NO_TASK = -1, -2


def uav_color(uav_id: int | str) -> Rgb:
    """The colour of a UAV everywhere in the recording."""
    if isinstance(uav_id, (int, np.integer)):
        return UAV_COLORS[int(uav_id) % len(UAV_COLORS)]
    return UAV_COLORS[zlib.crc32(str(uav_id).encode()) % len(UAV_COLORS)]


def dimmed(color: Rgb, factor: float = 0.6) -> Rgb:
    return tuple(int(round(c * factor + 255 * (1 - factor) * 0.15)) for c in color)  # type: ignore[return-value]


def lightened(color: Rgb, factor: float = 0.5) -> Rgb:
    return tuple(int(round(c + (255 - c) * factor)) for c in color)  # type: ignore[return-value]
