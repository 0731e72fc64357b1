"""The repository cites only itself: no reference design outside the checkout, no dangling § citations.

docs/design.md is the design. Code and docs cite its sections as
"docs/design.md §N" (or "[design.md](design.md) §N" inside docs/), and
each cited section must exist as a heading there. The code names it cites
(``planner.model.evaluate``, the SITL handlers of §8.2) must exist too, so
the document cannot silently drift from the tree it describes.
"""

from __future__ import annotations

import importlib
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DESIGN = ROOT / "docs" / "design.md"
THIS = Path(__file__).resolve().relative_to(ROOT).as_posix()

FORBIDDEN = ("../shared", "shared/DESIGN", "DESIGN §", "STYLE §")
# "design.md §4", "design.md) §2, §8", "docs/design.md §4 E15", "design.md §8's"
CITATION = re.compile(r"design\.md\)?((?:\s*(?:,|and)?\s*§\d+(?:\.\d+)*)+)(?:\s+(E\d+))?")
SECTION = re.compile(r"§(\d+(?:\.\d+)*)")
HEADING = re.compile(r"^#{1,6}\s+§(\d+(?:\.\d+)*)\b", re.M)
EQUATION_DEF = re.compile(r"\*\*(E\d+) \(")
DOTTED = re.compile(r"`((?:planner|sitl|mecflight)(?:\.[A-Za-z_]\w*)+)`")


def _tracked_files() -> list[Path]:
    try:
        out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    return [ROOT / name for name in out.decode().split("\0") if name and name != THIS]


def _text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except (UnicodeDecodeError, FileNotFoundError, IsADirectoryError):
        return ""


def _headings() -> set[str]:
    return set(HEADING.findall(DESIGN.read_text(encoding="utf-8")))


def _equations() -> set[str]:
    return set(EQUATION_DEF.findall(DESIGN.read_text(encoding="utf-8")))


def test_no_tracked_file_cites_a_design_outside_the_repo():
    hits = []
    for path in _tracked_files():
        for lineno, line in enumerate(_text(path).splitlines(), 1):
            for word in FORBIDDEN:
                if word in line:
                    hits.append(f"{path.relative_to(ROOT)}:{lineno}: {word!r}")
    assert not hits, "cite docs/design.md instead:\n" + "\n".join(hits)


def test_every_cited_section_and_equation_exists():
    headings, equations = _headings(), _equations()
    assert {"1", "2", "4", "8", "11"} <= headings  # the numbered sections themselves
    missing, cited = [], 0
    for path in _tracked_files() + [DESIGN]:
        for lineno, line in enumerate(_text(path).splitlines(), 1):
            for sections, eq in CITATION.findall(line):
                for number in SECTION.findall(sections):
                    cited += 1
                    if number not in headings:
                        missing.append(f"{path.relative_to(ROOT)}:{lineno}: §{number}")
                if eq and eq not in equations:
                    missing.append(f"{path.relative_to(ROOT)}:{lineno}: {eq}")
    assert cited >= 15, "expected the module docstrings to cite docs/design.md"
    assert not missing, "cited but not in docs/design.md:\n" + "\n".join(missing)


def test_design_cross_references_resolve():
    text = DESIGN.read_text(encoding="utf-8")
    headings, equations = _headings(), _equations()
    body = HEADING.sub("", text)
    dangling = sorted({n for n in SECTION.findall(body) if n not in headings})
    assert not dangling, f"docs/design.md refers to missing sections: {dangling}"
    used = set(re.findall(r"\b(E\d+)\b", text))
    assert not used - equations, f"equations used but never defined: {sorted(used - equations)}"
    numbers = sorted(int(e[1:]) for e in equations)
    assert numbers == list(range(1, len(numbers) + 1)), "equations must be numbered E1, E2, … without gaps"


def _resolve(dotted: str) -> bool:
    parts = dotted.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:cut]))
        except ImportError:
            continue
        for name in parts[cut:]:
            if not hasattr(obj, name):
                return False
            obj = getattr(obj, name)
        return True
    return False


def test_code_names_in_the_design_exist():
    text = DESIGN.read_text(encoding="utf-8")
    names = sorted(set(DOTTED.findall(text)))
    assert len(names) > 40
    stale = [n for n in names if not _resolve(n)]
    assert not stale, f"docs/design.md names code that does not exist: {stale}"


def _mavlink_rows() -> list[list[str]]:
    text = DESIGN.read_text(encoding="utf-8")
    table = text[text.index("### §8.2"):text.index("### §8.3")]
    rows = [[c.strip() for c in line.strip().strip("|").split("|")] for line in table.splitlines()
            if line.startswith("| ") and not line.startswith("| message")]
    assert len(rows) > 25 and all(len(r) == 4 for r in rows)
    return rows


def test_mavlink_table_names_existing_handlers():
    from mecflight.bridge.mavsdk_backend import MavsdkBackend
    from mecflight.bridge.pymavlink_backend import PymavlinkBackend
    from sitl.vehicle import Vehicle

    rows = _mavlink_rows()
    sitl_names = {n for r in rows for n in re.findall(r"`(_\w+|run_command|statustext)`", r[2])}
    from sitl import services, telemetry

    builders = {n for r in rows for n in re.findall(r"`telemetry\.(\w+)`", r[2])}
    assert len(sitl_names) > 10 and len(builders) >= 8
    missing = sorted(f"Vehicle.{n}" for n in sitl_names if not hasattr(Vehicle, n))
    missing += sorted(f"sitl.telemetry.{n}" for n in builders if not hasattr(telemetry, n))

    service_names = {n for r in rows for n in re.findall(r"`services\.(\w+)`", r[2])}
    assert len(service_names) >= 6
    missing += sorted(f"sitl.services.{n}" for n in service_names if not hasattr(services, n))
    for backend, cls in (("pymavlink", PymavlinkBackend), ("mavsdk", MavsdkBackend)):
        names = {n for r in rows for n in re.findall(backend + r" `(\w+)`", r[3])}
        assert names, backend
        missing += sorted(f"{cls.__name__}.{n}" for n in names if not hasattr(cls, n))
    assert not missing, f"§8.2 names handlers that do not exist: {missing}"
