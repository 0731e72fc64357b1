"""The GCS side of the mission protocol for SITL tests: an upload driven by the vehicle's requests, every wait bounded."""

from __future__ import annotations

import asyncio
from typing import Callable, Sequence

from pymavlink.dialects.v20 import common as mavlink

__all__ = ["upload", "wire_rows"]

_INVALID_SEQUENCE = mavlink.MAV_MISSION_INVALID_SEQUENCE


async def upload(client, items: Sequence[tuple], kind: int = 0, answer: Callable[[int], bool] | None = None,
                 timeout: float = 60.0):
    """MISSION_COUNT, then each requested item (those ``answer(seq)`` allows); the vehicle's final MISSION_ACK (not
    an INVALID_SEQUENCE, which ends no upload).

    ``timeout`` is wall seconds for the whole exchange: 9 fence items take 0.03 s on a quiet machine, and took
    over 10 s with both cores held by busy loops beside two test workers (each item then crossed the loop in
    0.3–0.7 s and was requested again, every request answered), so the margin is wide.

    ``items``: MISSION_ITEM_INT's fields from seq to z (seq, frame, command, current, autocontinue, param1 … 4,
    x, y, z); ``kind``: MAV_MISSION_TYPE (0 the mission); ``client``: the tests' pymavlink client (``mark``, ``messages``, ``send``, ``mav``)."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout
    k = client.mark()
    client.send(client.mav.mission_count_encode(1, 1, len(items), kind))
    while loop.time() < deadline:
        if k >= len(client.messages):
            await asyncio.sleep(0.002)
            continue
        _t, msg = client.messages[k]
        k += 1
        if msg.get_type() == "MISSION_ACK" and msg.mission_type == kind:
            if msg.type == _INVALID_SEQUENCE:  # ArduPilot's answer to a duplicate (we answer every request); it goes on
                continue
            return msg
        if msg.get_type() == "MISSION_REQUEST_INT" and msg.mission_type == kind and (answer is None or answer(msg.seq)):
            client.send(client.mav.mission_item_int_encode(1, 1, *items[msg.seq][:12], kind))
    raise TimeoutError("upload did not end within the timeout")


def wire_rows(items) -> list[tuple]:
    """:class:`~mecflight.bridge.mission_client.WireItem` s as :func:`upload`'s rows (not current, autocontinue)."""
    return [(seq, it.frame, it.command, 0, 1, *it.params, it.x, it.y, it.z) for seq, it in enumerate(items)]
