"""tools/bench_bridge.py on ports it cannot listen on: one line naming ``--port-offset``, exit 2, no traceback, and
the SITL it started is stopped and its scenario file removed."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]


def _bench(port_offset: int, tmp_path: Path) -> subprocess.CompletedProcess:
    done = subprocess.run([sys.executable, str(ROOT / "tools" / "bench_bridge.py"), "--duration", "1", "--vehicles", "1",
                           "--port-offset", str(port_offset)], capture_output=True, text=True, timeout=120, cwd=ROOT,
                          env={**os.environ, "TMPDIR": str(tmp_path)})
    assert not list(tmp_path.glob("bench_bridge_*")), "the benchmark left its scenario directory behind"
    return done


def test_a_port_past_65535_is_one_line_exit_2(tmp_path):
    done = _bench(999_999, tmp_path)
    assert done.returncode == 2, done.stderr
    assert "Traceback" not in done.stderr
    [line] = [x for x in done.stderr.splitlines() if x.startswith("--port-offset: 999999: ")]
    assert "127.0.0.1:1014539" in line


def test_a_port_in_use_is_one_line_exit_2(port_offset, tmp_path):
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", 14540 + port_offset))  # the tap's first vehicle port (instance 0)
    try:
        done = _bench(port_offset, tmp_path)
    finally:
        taken.close()
    assert done.returncode == 2, done.stderr
    assert "Traceback" not in done.stderr
    assert f"--port-offset: {port_offset}: the wire tap cannot listen on 127.0.0.1:{14540 + port_offset}" in done.stderr
