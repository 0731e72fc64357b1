"""Port offsets for integration tests: one allocator per test process, disjoint across xdist workers and children.

Each test takes a fresh offset (PX4 SITL ports + offset). An offset's ports lie in
``SPAN`` (14540 … 14599 and 18570 … 18599 plus the offset), so two offsets 40 apart
meet (the first one's 14580 is the second one's 14540): in one process that is fine,
its tests run one after another and the next offset is only handed out once its first
ports are free, but tests running side by side need offsets whose spans never meet.

So the usable offsets are cut into one *lane* per pytest-xdist worker (one lane in a
plain run), a lane's offsets ``STEP`` apart and lanes ``GAP`` ports apart, so no port of
one lane is a port of another. A process draws its lane's offsets in turn, from a slot
of its own (other pytest runs may share the machine), wrapping round at the lane's end
(a run draws a few dozen per lane, far fewer than a lane holds); an offset whose first
ports are taken (another run's test) is skipped.

A test run in a child process (``tests/support/isolated.py``) gets the offset its parent
drew for it through ``MECFLIGHT_PORT_OFFSET`` and goes on from there in the same lane
(its xdist variables are its parent's): a child's own counter would start again at the
lane's first offset and reuse ports, since its draws never reach the parent.
"""

from __future__ import annotations

import os
import socket
import zlib

ENV = "MECFLIGHT_PORT_OFFSET"
STEP = 40
FIRST = 4000  # the lowest offset: clear of the default ports a real autopilot or a developer's SITL uses
SPAN = 18600 - 14540  # the ports of one offset, from the first API port to past the last GCS port
GAP = SPAN + STEP  # between the last offset of a lane and the first of the next
TOP = 40000  # the highest offset `mecflight fly --sitl-port-offset` and `mecflight sitl --port-offset` take
_PROBED = (14540, 14541, 14542, 14543, 14550, 14580, 14581, 14582, 14583, 18570, 18571, 18572, 18573)


def lane(worker: int, workers: int) -> tuple[int, int]:
    """``(first offset, number of offsets)`` of worker ``worker``'s lane (of ``workers``): every port any of its
    offsets uses lies apart from every port of another lane's offsets."""
    width = (TOP - FIRST + GAP) // workers // STEP * STEP  # a lane's offsets and the gap after it
    slots = (width - GAP) // STEP + 1
    if slots < 10:
        raise RuntimeError(f"{workers} workers leave {slots} port offsets each; run fewer workers")
    return FIRST + worker * width, slots


def _where(environ) -> tuple[int, int, int]:
    """This process's lane (first offset, slots) and the slot it draws first."""
    worker = environ.get("PYTEST_XDIST_WORKER", "")
    if worker.startswith("gw"):
        first, slots = lane(int(worker[2:]), int(environ.get("PYTEST_XDIST_WORKER_COUNT", "1")))
        start = zlib.crc32(environ.get("PYTEST_XDIST_TESTRUNUID", "").encode())  # the same in every worker of a run
    else:
        first, slots = lane(0, 1)
        start = os.getpid()
    if environ.get(ENV):
        start = (int(environ[ENV]) - first) // STEP
    return first, slots, start % slots


class _Allocator:
    def __init__(self, first: int, slots: int, start: int) -> None:
        self.first, self.slots = first, slots
        self._next = start

    def draw(self) -> int:
        slot, self._next = self._next, (self._next + 1) % self.slots
        return self.first + STEP * slot


_ALLOCATOR = _Allocator(*_where(os.environ))


def _ports_free(offset: int) -> bool:
    """Whether the PX4 SITL ports of instances 0-3 at ``offset`` are free on loopback (UDP)."""
    for port in _PROBED:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind(("127.0.0.1", port + offset))
        except OSError:
            return False
        finally:
            sock.close()
    return True


def next_offset() -> int:
    """A port offset no other test of this run uses, its first ports free when handed out (an isolated child's
    counter starts at the offset its parent drew for it)."""
    for _ in range(100):
        offset = _ALLOCATOR.draw()
        if _ports_free(offset):
            return offset
    raise RuntimeError("no free port offset in 100 tries")
