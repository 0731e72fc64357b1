"""The package layering of docs/design.md §2, read from the source with ``ast``.

planner/ and sitl/ sit at the bottom and never import mecflight/; they never
import each other; only planner/ imports the convex solvers.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SOLVERS = {"cvxpy", "clarabel", "osqp", "scs", "ecos"}


def _imports(package: str) -> dict[str, set[str]]:
    """module path -> top-level names it imports (absolute imports; relative ones stay in the package)."""
    out = {}
    for path in sorted((ROOT / package).rglob("*.py")):
        names = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                names |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split(".")[0])
        out[str(path.relative_to(ROOT))] = names
    return out


@pytest.mark.parametrize("package, forbidden", [
    ("planner", {"mecflight", "sitl", "pymavlink", "mavsdk"}),
    ("sitl", {"mecflight", "planner", *SOLVERS}),
])
def test_bottom_packages_import_down_only(package, forbidden):
    bad = {m: sorted(names & forbidden) for m, names in _imports(package).items() if names & forbidden}
    assert not bad, bad


def test_only_planner_imports_the_convex_solvers():
    bad = {m: sorted(names & SOLVERS) for m, names in _imports("mecflight").items() if names & SOLVERS}
    assert not bad, bad


def test_the_rules_see_real_imports():
    """A guard on the guard: the scan does find the imports it should."""
    assert "numpy" in _imports("planner")["planner/model.py"]
    assert "pymavlink" in _imports("sitl")["sitl/codec.py"]
    assert {"planner", "sitl"} <= set().union(*_imports("mecflight").values())


def test_no_module_is_much_over_600_lines():
    """A reader should not have to page through a thousand-line module to change one thing."""
    sizes = {str(p.relative_to(ROOT)): len(p.read_text(encoding="utf-8").splitlines())
             for pkg in ("planner", "sitl", "mecflight") for p in (ROOT / pkg).rglob("*.py")}
    assert not {m: n for m, n in sizes.items() if n > 650}, sorted(sizes.items(), key=lambda kv: -kv[1])[:5]


def test_no_product_module_imports_another_modules_private_names():
    """A split made for the size cap must not leave private coupling behind: what a sibling uses is public."""
    bad = []
    for pkg in ("planner", "sitl", "mecflight"):
        for path in sorted((ROOT / pkg).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module \
                        and node.module.split(".")[0] in ("planner", "sitl", "mecflight"):
                    private = [a.name for a in node.names if a.name.startswith("_") and not a.name.startswith("__")]
                    if private:
                        bad.append((str(path.relative_to(ROOT)), node.module, private))
    assert not bad, bad
