"""What the project imports from outside, checked against what it declares.

Every third-party package imported anywhere (the packages, the tests, the benchmarks; at
the top of a module or inside a function) is declared in pyproject.toml, in the
dependencies or in an extra. Among the shipped packages the codec is the only module that
imports pymavlink: everything else speaks MAVLink through it. The tests and benchmarks may
import pymavlink as the independent reference they check the codec against.
"""

from __future__ import annotations

import ast
import re
import sys
import tomllib
from importlib.metadata import packages_distributions
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OURS = ("mavctl", "sitl_plant", "tools", "tests", "bench")
SHIPPED = ("mavctl", "sitl_plant", "tools")
CODEC = "mavctl/link/codec.py"
# pymavlink imports outside the codec that remain, each with what removing it takes; an
# entry that no longer imports it fails the test, so the list only shrinks.
KNOWN_PYMAVLINK: dict[str, str] = {}


def _top_level_imports(path: Path) -> set[str]:
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
            out.add(node.module.split(".")[0])
    return out


def _normal(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _declared() -> set[str]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    reqs = list(project["dependencies"])
    for extra in project["optional-dependencies"].values():
        reqs += extra
    names = set()
    for req in reqs:
        match = re.match(r"[A-Za-z0-9][A-Za-z0-9._-]*", req)
        assert match, req
        names.add(_normal(match.group(0)))
    return names


def _files(packages: tuple[str, ...]) -> list[Path]:
    return sorted(p for pkg in packages for p in (ROOT / pkg).rglob("*.py"))


def test_every_imported_package_is_declared() -> None:
    declared = _declared()
    distributions = packages_distributions()
    missing: dict[str, list[str]] = {}
    for path in _files(OURS):
        for name in _top_level_imports(path):
            if name in sys.stdlib_module_names or name in OURS or name == "__future__":
                continue
            # the distributions that install this import name (itself when none is installed)
            dists = {_normal(d) for d in distributions.get(name, [name])}
            if not dists & declared:
                missing.setdefault(name, []).append(str(path.relative_to(ROOT)))
    assert not missing, f"imported but not declared in pyproject.toml: {missing}"


def test_the_codec_is_the_only_pymavlink_import_of_the_shipped_packages() -> None:
    found = {
        str(p.relative_to(ROOT)) for p in _files(SHIPPED) if "pymavlink" in _top_level_imports(p)
    }
    assert CODEC in found
    assert not found - {CODEC} - set(KNOWN_PYMAVLINK), sorted(found - {CODEC})
    gone = sorted(set(KNOWN_PYMAVLINK) - found)
    assert not gone, f"no longer imports pymavlink: remove from KNOWN_PYMAVLINK: {gone}"
