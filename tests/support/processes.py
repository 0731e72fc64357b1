"""Child processes of integration tests: stop them, read their output up to a line; every wait bounded."""

from __future__ import annotations

import asyncio
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from typing import Iterable

__all__ = ["StderrLines", "kill_all", "mecflight_process", "read_until", "stop_process"]


def stop_process(proc: subprocess.Popen, sig: int = signal.SIGTERM, wait_s: float = 10.0) -> None:
    """Send ``sig`` to a still-running ``proc`` and wait ``wait_s``; SIGKILL it if it has not ended by then."""
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(wait_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)


async def read_until(proc, needle: str, seen: list[str], timeout: float) -> str:
    """The first stdout line of an asyncio subprocess containing ``needle``; every line read goes to ``seen``."""
    async def scan():
        while True:
            raw = await proc.stdout.readline()
            if not raw:
                raise AssertionError(f"the process exited before printing {needle!r}: {seen[-20:]}")
            line = raw.decode(errors="replace").strip()
            seen.append(line)
            if needle in line:
                return line
    return await asyncio.wait_for(scan(), timeout)


def kill_all(procs: Iterable[subprocess.Popen]) -> None:
    """SIGKILL every one of ``procs`` still running and reap it (a test's cleanup)."""
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)


def mecflight_process(*args: str, **kwargs) -> subprocess.Popen:
    """``python -m mecflight ARGS`` as a text-mode child, with a terminal width that keeps its lines whole."""
    return subprocess.Popen([sys.executable, "-m", "mecflight", *args], text=True,
                            env={**os.environ, "COLUMNS": "200"}, **kwargs)


class StderrLines(threading.Thread):
    """A child's stderr, line by line, into a queue: every wait for a line is bounded."""

    def __init__(self, proc: subprocess.Popen) -> None:
        super().__init__(daemon=True)
        self.proc, self.lines, self.seen = proc, queue.Queue(), []
        self.start()

    def run(self) -> None:
        for line in self.proc.stderr:
            self.lines.put(line)
        self.lines.put(None)

    def until(self, pattern: str, count: int, timeout_s: float) -> None:
        """Wait for ``count`` lines matching ``pattern``; AssertionError on the timeout or the child's exit."""
        deadline, hits = time.monotonic() + timeout_s, 0
        while hits < count:
            try:
                line = self.lines.get(timeout=max(0.01, deadline - time.monotonic()))
            except queue.Empty:
                raise AssertionError(f"no {pattern!r} within {timeout_s} s: {''.join(self.seen[-30:])}") from None
            if line is None:
                self.proc.wait(10)
                raise AssertionError(f"exited ({self.proc.returncode}) before {pattern!r}: {''.join(self.seen[-30:])}")
            self.seen.append(line)
            hits += bool(re.search(pattern, line))
