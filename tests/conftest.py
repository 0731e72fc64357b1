"""Suite-wide plugins and the pytest-xdist grouping.

* ``isolated`` runs MAVSDK-loading tests in a child process (see tests/support/isolated.py).
* Under ``--dist loadgroup`` (pyproject's addopts), the wall-clock modules (``_WALL_CLOCK``) share one
  worker, one test at a time; a test module with module- or class-scoped
  fixtures of its own runs on one worker, so a fixture that flies a mission or plans a scenario
  is set up once, not once per worker. A module whose shared fixtures are cheap and whose tests
  are long says ``pytest.mark.spread`` to have them spread over the workers instead. An
  explicit ``xdist_group`` mark (tests that must not run side by side) wins over both.
"""

from __future__ import annotations

import pytest

pytest_plugins = ["tests.support.isolated"]

_SHARED_SCOPES = ("module", "class")

# Modules whose tests fly, fail over or time out on the wall clock (SITL speed-ups ×1 … ×10, signals, MAVSDK):
# they run one after another on one worker, so that two of them never share the 2 cores with each other; the
# other worker takes the CPU-bound tests, which a wall-clock test must stand beside anyway (a loaded machine).
_WALL_CLOCK = frozenset(f"tests/integration/{name}.py" for name in (
    "test_fly", "test_fly_mission_kill", "test_fly_resume", "test_fly_resume_mission", "test_fly_resume_relaunch",
    "test_mission_client", "test_nofly_fence", "test_reliability_links", "test_reliability_security",
    "test_sitl_failsafes", "test_sitl_fuzz", "test_sitl_mavproxy", "test_sitl_mavsdk", "test_sitl_mavsdk_fuzz",
    "test_sitl_mission_clients", "test_sitl_missions", "test_sitl_protocol", "test_signals", "test_sitl_cli",
    "test_fly_cli_faults"))
_WALL_CLOCK_APART = False  # trial: with 2 workers at most two tests run at once, wall-clock or not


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


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if _WALL_CLOCK_APART and _module_id(item) in _WALL_CLOCK and item.get_closest_marker("xdist_group") is None:
            item.add_marker(pytest.mark.xdist_group("wall_clock"))
        elif item.get_closest_marker("xdist_group") is None and item.get_closest_marker("spread") is None \
                and _shares_a_module_fixture(item):
            item.add_marker(pytest.mark.xdist_group(_module_id(item)))
