"""MAVLink ``.tlog`` writer (and reader): each message prefixed by a big-endian uint64 Unix time in µs.

The format MAVProxy, QGroundControl and pymavlink's ``mavutil.mavlink_connection``
read. Both directions of a vehicle's traffic go into one file, in the order
sent or received. Timestamps are the mission clock mapped to Unix time, so a
flight at speed-up K replays at its mission pace.

Crash safety: records are collected in memory and go to the file (unbuffered, one
``write`` per batch) at least every ``flush_interval_s`` wall seconds and whenever
64 KiB are pending, always at a record boundary. A ground station killed
mid-flight (SIGKILL) leaves a tlog that ends with a whole record and misses at
most the last second. The check runs on each write: a vehicle link is never
silent for a second (HEARTBEAT is 1 Hz, telemetry streams 2-20 Hz).
"""

from __future__ import annotations

import struct
import time
from pathlib import Path
from typing import Callable, Iterator, Sequence

__all__ = ["TlogWriter", "read_tlog"]

_STAMP = struct.Struct(">Q")
_BATCH_BYTES = 1 << 16


class TlogWriter:
    """``clock`` (wall seconds, monotonic) decides when a batch is due; injectable for tests."""

    def __init__(self, path: str | Path, flush_interval_s: float = 1.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb", buffering=0)  # our own batches: never half a record on disk
        self._pending = bytearray()
        self._interval_s = float(flush_interval_s)
        self._clock = clock
        self._flushed_at = clock()
        self.count = 0

    def write(self, unix_us: int, packet: bytes) -> None:
        if self._file.closed:
            return
        self._pending += _STAMP.pack(unix_us)
        self._pending += packet
        self.count += 1
        if len(self._pending) >= _BATCH_BYTES or self._clock() - self._flushed_at >= self._interval_s:
            self.flush()

    def write_frames(self, unix_us: int, data: bytes, frames: Sequence[tuple[int, int, int, int, int]]) -> None:
        """:meth:`write` of each frame of a datagram, all at ``unix_us``: ``frames`` are its (start, length, ...)
        back to back from byte 0 (:meth:`sitl.wire.FrameCodec.split`), so one frame is the whole datagram."""
        if self._file.closed:
            return
        stamp = _STAMP.pack(unix_us)
        pending = self._pending
        if len(frames) == 1:
            pending += stamp
            pending += data
        else:
            for f in frames:
                pending += stamp
                pending += data[f[0]:f[0] + f[1]]
        self.count += len(frames)
        if len(pending) >= _BATCH_BYTES or self._clock() - self._flushed_at >= self._interval_s:
            self.flush()

    def flush(self) -> None:
        """Write what is pending (whole records) to the file."""
        if self._file.closed:
            return
        self._flushed_at = self._clock()
        if self._pending:
            view = memoryview(self._pending)
            while view:  # a regular file takes it in one call; the loop is for a short write
                view = view[self._file.write(view):]
            view.release()
            self._pending.clear()

    def close(self) -> None:
        if not self._file.closed:
            self.flush()
            self._file.close()

    def __enter__(self) -> "TlogWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_tlog(path: str | Path, types: Sequence[str]) -> Iterator[tuple[float, object]]:
    """(Unix time s, message) for each message of ``types`` in a tlog, through pymavlink's own reader.

    ``robust_parsing``: a tlog cut by a SIGKILL mid-record ends in a partial record, skipped."""
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(path), robust_parsing=True)
    try:
        while True:
            msg = log.recv_match(type=list(types))
            if msg is None:
                return
            yield msg._timestamp, msg
    finally:
        log.close()
