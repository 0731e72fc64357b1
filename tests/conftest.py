"""Suite-wide plugins and the pytest-xdist grouping.

* ``isolated`` runs MAVSDK-loading tests in a child process (see tests/support/isolated.py).
* Under ``--dist loadgroup`` (pyproject's addopts), a test module with module- or class-scoped
  fixtures of its own runs on one worker, so a fixture that flies a mission or plans a scenario
  is set up once, not once per worker. A module whose shared fixtures are cheap and whose tests
  are long says ``pytest.mark.spread`` to have them spread over the workers instead. An
  explicit ``xdist_group`` mark (tests that must not run side by side) wins over both.
"""

from __future__ import annotations

import pytest

pytest_plugins = ["tests.support.isolated"]

_SHARED_SCOPES = ("module", "class")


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
        if item.get_closest_marker("xdist_group") is None and item.get_closest_marker("spread") is None \
                and _shares_a_module_fixture(item):
            item.add_marker(pytest.mark.xdist_group(_module_id(item)))
