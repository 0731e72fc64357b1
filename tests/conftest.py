"""Suite-wide plugins and the pytest-xdist grouping.

* ``isolated`` runs MAVSDK-loading tests in a child process (see tests/support/isolated.py).
* Under ``--dist loadgroup`` (pyproject's addopts), a test module with module- or class-scoped
  fixtures of its own runs on one worker, so a fixture that flies a mission or plans a scenario
  is set up once, not once per worker. A module whose shared fixtures are cheap and whose tests
  are long says ``pytest.mark.spread`` to have them spread over the workers instead. An
  explicit ``xdist_group`` mark (tests that must not run side by side) wins over both.
* A test marked ``wallclock`` spends most of its time waiting on the wall clock (a real-time flight, a process
  killed and restarted): all of them run one after another on one worker (the group ``wallclock``), beside the
  CPU-bound rest on the others. On two cores, three workers so keep both cores busy while a flight waits, and two
  wall-clock tests never share the machine with each other.
* The worker whose first test is a wall-clock one keeps its priority; every other worker lowers its own (``nice``
  +10) before its first test. The CPU-bound tests then take what the wall-clock tests' flights and controller
  starts leave, instead of slowing them down: those are the suite's longest chain, and the flights that must keep
  up with the wall clock are the tests a busy machine can break. (pytest-xdist hands each worker the largest groups
  first, and ``wallclock`` is one of the three largest, so it is the first test of its worker.)
* The session starts by byte-compiling the checkout's packages: about 120 tests start ``python -m mecflight`` (or
  a tool) from the checkout, and where the environment sets ``PYTHONDONTWRITEBYTECODE`` each of them would compile
  every module it imports again (0.35 s of CPU per process here).
* Once the tests are collected, what the process holds (the libraries, the collected tests: some 300 000 objects) is
  frozen out of the garbage collector's reach: it lives for the session, and every full collection walked all of
  it again (about 0.2 s each; a flight keeps a heap its host froze frozen, see mecflight/bridge/flight.py). Over
  tests/unit the collector's time went from 14.8 s to 6.6 s.
"""

from __future__ import annotations

import compileall
import gc
import os
from pathlib import Path

import pytest

pytest_plugins = ["tests.support.isolated"]

_SHARED_SCOPES = ("module", "class")
_REPO = Path(__file__).resolve().parents[1]


def pytest_sessionstart(session: pytest.Session) -> None:
    if hasattr(session.config, "workerinput"):
        return  # an xdist worker: the controller compiles once (a worker that imports first compiles in memory)
    for package in ("planner", "sitl", "mecflight", "tools"):
        compileall.compile_dir(_REPO / package, quiet=1)


_NICE_BESIDE_THE_CHAIN = 10
_PRIORITY_SET = pytest.StashKey[bool]()


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None):
    config = item.config  # a hook wrapper: an isolated item's child processes inherit the priority too
    if hasattr(config, "workerinput") and not config.stash.get(_PRIORITY_SET, False):
        config.stash[_PRIORITY_SET] = True
        if item.get_closest_marker("wallclock") is None and hasattr(os, "nice"):
            os.nice(_NICE_BESIDE_THE_CHAIN)
    yield


def _module_id(item: pytest.Item) -> str:
    return item.nodeid.split("::", 1)[0]


def _shares_a_module_fixture(item: pytest.Item) -> bool:
    """Whether ``item`` uses a module- or class-scoped fixture defined in its own module (not in a conftest)."""
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return False
    module = _module_id(item)
    return any(d.scope in _SHARED_SCOPES and d.baseid == module
               for defs in info.name2fixturedefs.values() for d in defs)


def pytest_collection_finish(session: pytest.Session) -> None:
    gc.collect()
    gc.freeze()


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if item.get_closest_marker("xdist_group") is not None:
            continue
        if item.get_closest_marker("wallclock") is not None:
            item.add_marker(pytest.mark.xdist_group("wallclock"))
        elif item.get_closest_marker("spread") is None and _shares_a_module_fixture(item):
            item.add_marker(pytest.mark.xdist_group(_module_id(item)))
