"""The ``isolated`` marker: a native abort in such a test fails that test, and the run goes on."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

INNER = '''
import os
import pytest

from tests.support import ports


def test_before():
    pass


@pytest.mark.isolated
def test_native_abort():
    print("about to abort")
    os.abort()


@pytest.mark.isolated
def test_isolated_passes(tmp_path):
    with open(os.environ["OFFSETS_FILE"], "a") as f:
        f.write(f"{ports.next_offset()} {os.getpid()}\\n")


@pytest.mark.isolated
@pytest.mark.parametrize("k", [1, 2])
def test_isolated_parametrized(k):
    with open(os.environ["OFFSETS_FILE"], "a") as f:
        f.write(f"{ports.next_offset()} {os.getpid()}\\n")
    assert k == 1, "the second one fails normally"


@pytest.mark.isolated
@pytest.mark.timeout(2)
def test_isolated_hangs():
    import time
    time.sleep(60)


def test_after():
    pass
'''


def test_native_abort_fails_only_its_test(tmp_path):
    suite = tmp_path / "suite"
    (suite / "tests").mkdir(parents=True)
    (suite / "tests" / "__init__.py").write_text("")
    (suite / "tests" / "conftest.py").write_text('pytest_plugins = ["tests.support.isolated"]\n')
    (suite / "tests" / "test_inner.py").write_text(textwrap.dedent(INNER))
    (suite / "pytest.ini").write_text("[pytest]\naddopts = -p no:cacheprovider --timeout=60\n")
    # the inner suite's "tests" package is a copy: it needs tests.support from this repository
    support = suite / "tests" / "support"
    support.mkdir()
    (support / "__init__.py").write_text("")
    for name in ("isolated.py", "ports.py"):
        (support / name).write_text((ROOT / "tests" / "support" / name).read_text())
    offsets = tmp_path / "offsets.txt"
    # The inner runs need pytest-timeout only: without the other installed plugins each of the six pytest starts
    # (this one and a child per isolated test) takes a fraction of the time.
    env = dict(os.environ, OFFSETS_FILE=str(offsets), PYTHONPATH=str(suite), PYTEST_DISABLE_PLUGIN_AUTOLOAD="1",
               PYTEST_PLUGINS="pytest_timeout")
    env.pop("MECFLIGHT_ISOLATED_REPORTS", None)
    env.pop("MECFLIGHT_PORT_OFFSET", None)
    proc = subprocess.run([sys.executable, "-m", "pytest", "-rA", "tests"], cwd=suite, env=env, capture_output=True,
                          text=True, timeout=240)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 1, out
    assert "3 failed, 4 passed" in out, out
    for name in ("test_before", "test_isolated_passes", "test_isolated_parametrized[1]", "test_after"):
        assert f"PASSED tests/test_inner.py::{name}" in out, out
    assert "FAILED tests/test_inner.py::test_native_abort" in out
    assert "FAILED tests/test_inner.py::test_isolated_parametrized[2]" in out
    assert "FAILED tests/test_inner.py::test_isolated_hangs" in out
    # the crash report carries the child's exit and faulthandler's dump
    assert "exited with signal SIGABRT" in out and "Fatal Python error: Aborted" in out, out
    assert "the second one fails normally" in out  # an ordinary failure comes back as the child reported it
    assert "Timeout" in out  # the child's own pytest-timeout ended the hang
    drawn = [line.split() for line in offsets.read_text().splitlines()]
    assert len(drawn) == 3 and len({pid for _o, pid in drawn}) == 3 and os.getpid() not in {p for _o, p in drawn}
    assert len({o for o, _pid in drawn}) == 3  # each child got its own port offset from the parent
