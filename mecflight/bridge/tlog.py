"""MAVLink ``.tlog`` writer: each message prefixed by a big-endian uint64 Unix time in µs.

The format MAVProxy, QGroundControl and pymavlink's ``mavutil.mavlink_connection``
read. Both directions of a vehicle's traffic go into one file, in the order
sent or received. Timestamps are the mission clock mapped to Unix time, so a
flight at speed-up K replays at its mission pace.
"""

from __future__ import annotations

import struct
from pathlib import Path

__all__ = ["TlogWriter"]

_STAMP = struct.Struct(">Q")


class TlogWriter:
    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb", buffering=1 << 16)
        self.count = 0

    def write(self, unix_us: int, packet: bytes) -> None:
        if self._file.closed:
            return
        self._file.write(_STAMP.pack(unix_us))
        self._file.write(packet)
        self.count += 1

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()

    def __enter__(self) -> "TlogWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
