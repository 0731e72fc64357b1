"""pytest plugin: ``@pytest.mark.isolated`` tests run in a child ``python -m pytest NODEID``.

Why: MAVSDK's native core can abort the interpreter (``Fatal Python error: Aborted``);
in-process, that ends the whole run and every later test never runs. In a child the
abort fails only that test, with the child's output (faulthandler's dump) as its
failure text. A fresh interpreter rather than ``fork()``: the parent may already hold
threads (Dask, MAVSDK's own), and a forked copy of a threaded process can deadlock.

* The child reports back through a JSON-lines file (pytest's own report
  serialisation, as pytest-xdist does), so its pass/fail/skip, captured output and
  durations show up in the parent as if run there.
* A child that dies mid-test yields a failed report for the phase it did not finish.
* The child runs under the test's own ``timeout``; the parent gives it that plus
  ``_START_MARGIN_S`` for interpreter start and collection, then kills it.
* Ports: the parent draws the test's ``port_offset`` from its own counter and passes
  it down (``MECFLIGHT_PORT_OFFSET``); the child goes on in its parent's xdist lane (its
  environment is the worker's), so children never reuse each other's ports, nor another
  worker's.
* Under pytest-xdist the child runs with ``-n 0``: it is one test, already on a worker.
* Items that use the ``mavsdk_autopilot`` fixture are marked automatically.

Loaded from ``tests/conftest.py``.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from _pytest.reports import TestReport

from tests.support import ports

ENV_REPORTS = "MECFLIGHT_ISOLATED_REPORTS"  # set in a child: where it writes its reports
_START_MARGIN_S = 120.0  # interpreter start, imports and collection in the child, on a loaded machine
_OUTPUT_TAIL = 12_000  # characters of the child's output kept in a crash report
_AUTO_FIXTURES = ("mavsdk_autopilot",)


def in_child() -> bool:
    return bool(os.environ.get(ENV_REPORTS))


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers", "isolated: run in a child pytest process, so a native crash fails only this test")
    if in_child():
        config.pluginmanager.register(_ChildReporter(config, Path(os.environ[ENV_REPORTS])), "isolated-child")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if any(name in getattr(item, "fixturenames", ()) for name in _AUTO_FIXTURES):
            item.add_marker(pytest.mark.isolated)


def _isolated_here(item: pytest.Item) -> bool:
    return not in_child() and item.get_closest_marker("isolated") is not None


@pytest.hookimpl(optionalhook=True, tryfirst=True)
def pytest_timeout_set_timer(item, settings):
    """The parent does not time an isolated item: the child times the test, the parent the child."""
    return True if _isolated_here(item) else None


@pytest.hookimpl(optionalhook=True, tryfirst=True)
def pytest_timeout_cancel_timer(item):
    return True if _isolated_here(item) else None


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None):
    if not _isolated_here(item):
        return None
    ihook = item.ihook
    ihook.pytest_runtest_logstart(nodeid=item.nodeid, location=item.location)
    for report in run_in_child(item):
        ihook.pytest_runtest_logreport(report=report)
    ihook.pytest_runtest_logfinish(nodeid=item.nodeid, location=item.location)
    # This item set nothing up here, but the one before it may have left module or class
    # fixtures up for it: release what the next item does not share, as the default protocol would.
    setup_state = getattr(item.session, "_setupstate", None)
    if setup_state is not None:
        setup_state.teardown_exact(nextitem)
    return True


def _timeout_s(item: pytest.Item) -> float:
    marker = item.get_closest_marker("timeout")
    if marker is not None and (marker.args or "timeout" in marker.kwargs):
        return float(marker.args[0] if marker.args else marker.kwargs["timeout"])
    value = item.config.getoption("timeout", None)
    return float(value) if value else 300.0


def run_in_child(item: pytest.Item) -> list[TestReport]:
    config = item.config
    timeout_s = _timeout_s(item)
    with tempfile.TemporaryDirectory(prefix="isolated-") as tmp:
        reports_path = Path(tmp) / "reports.jsonl"
        env = dict(os.environ, **{ENV_REPORTS: str(reports_path), ports.ENV: str(ports.next_offset())})
        cmd = [sys.executable, "-X", "faulthandler", "-m", "pytest", item.nodeid, "-q", "-p", "no:cacheprovider",
               "--rootdir", str(config.rootpath), f"--timeout={timeout_s:g}"]
        if config.pluginmanager.hasplugin("xdist"):
            cmd += ["-n", "0"]  # the child is one test, already on a worker: no workers of its own
        if config.inipath is not None:
            cmd += ["-c", str(config.inipath)]
        start = time.time()
        try:
            proc = subprocess.run(cmd, cwd=config.rootpath, env=env, capture_output=True, text=True,
                                  errors="replace", timeout=timeout_s + _START_MARGIN_S)
            returncode, output = proc.returncode, proc.stdout + proc.stderr
        except subprocess.TimeoutExpired as exc:
            returncode = None
            output = _text(exc.stdout) + _text(exc.stderr)
        lines = reports_path.read_text().splitlines() if reports_path.exists() else []
    reports = [config.hook.pytest_report_from_serializable(config=config, data=json.loads(line)) for line in lines]
    reports = [r for r in reports if isinstance(r, TestReport) and r.nodeid == item.nodeid]
    done = {r.when for r in reports}
    if "teardown" in done:
        return reports
    if returncode is None:
        why = f"the child pytest did not finish within {timeout_s + _START_MARGIN_S:g} s and was killed"
    else:
        why = f"the child pytest exited with {_describe(returncode)} before the test finished"
    when = next(w for w in ("setup", "call", "teardown") if w not in done)
    longrepr = f"{why} ({when} phase); its output:\n{output[-_OUTPUT_TAIL:]}"
    failed = TestReport(item.nodeid, item.location, {k: 1 for k in item.keywords}, "failed", longrepr, when,
                        duration=time.time() - start, start=start, stop=time.time())
    reports.append(failed)
    if when != "teardown":
        reports.append(TestReport(item.nodeid, item.location, {}, "passed", None, "teardown"))
    return reports


def _text(data) -> str:
    if data is None:
        return ""
    return data.decode("utf-8", "replace") if isinstance(data, bytes) else data


def _describe(returncode: int) -> str:
    if returncode < 0:
        try:
            return f"signal {signal.Signals(-returncode).name}"
        except ValueError:
            return f"signal {-returncode}"
    return f"exit status {returncode}"


class _ChildReporter:
    """In the child: every test report, serialised, one JSON line each, for the parent."""

    def __init__(self, config: pytest.Config, path: Path) -> None:
        self.config = config
        self.path = path

    def pytest_runtest_logreport(self, report: TestReport) -> None:
        data = self.config.hook.pytest_report_to_serializable(config=self.config, report=report)
        with self.path.open("a", encoding="utf-8") as f:
            f.write(json.dumps(data) + "\n")
