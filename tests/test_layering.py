"""The layering of the packages, enforced: which part may import which.

docs/architecture.md draws the parts and their arrows. Every import counts, at the top of a
module or inside a function (a deferred import is still a dependency). An arrow not allowed
here fails the test with the file, the line and the rule it breaks.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("mavctl", "sitl_plant", "tools")

# The pure parts both ends use: conversions, the airframe, errors, file helpers, metrics,
# the flight judge, the trace columns. They import nothing of the project but each other.
BASE = {
    "mavctl.frames",
    "mavctl.airframe",
    "mavctl.errors",
    "mavctl.exitcodes",
    "mavctl.atomic",
    "mavctl.tomlfiles",
    "mavctl.outdir",
    "mavctl.metrics",
    "mavctl.judge",
    "mavctl.rows",
    "mavctl.trace",
    "mavctl.trace_spill",  # the trace's spill file (not compiled: weak references)
    "mavctl.calibration",  # the Solo's constants identified from its log (numbers only)
    "mavctl",  # the package itself: its version, nothing else
}
# The asyncio helpers of the adapters (timerfd wake-ups, a quiet GC, the faulty link's
# delivery on a socket): I/O, so not base, but used by both ends' adapters.
IO = {"mavctl.realtime"}
# The command-line flags both programs share (link faults, signing): argparse over the wire.
FLAGS = {"mavctl.flags"}
# The command-line layer: the entry point and the command modules built on its helpers.
COMMANDS = {"mavctl.cli", "mavctl.vehicle_run", "mavctl.accel_build"}
# The loader of the compiled hot path, which every entry point calls first.
LOADER = {"mavctl.accel", "mavctl.workers"}
# The wire: the codec (the one pymavlink import), signing, link faults and the wire contract
# (full scale, bandwidth, limits, rates), which both the bridge and the vehicle speak.
WIRE = {"mavctl.link.codec", "mavctl.link.signing", "mavctl.link.faults", "mavctl.link.contract"}
# The packages that are parts of their own: every module inside is of its package's part.
PARTS = {
    "mavctl.control": "control",  # the controllers behind one Protocol
    "mavctl.link": "link",  # the sans-I/O session (the wire modules above excepted)
    "sitl_plant": "plant",  # the bundled vehicle
    "mavctl.run": "run",  # a run's assembly and the adapters that fly a session
    "mavctl.recording": "recording",  # a run's files: MCAP, tlog, manifest, recover, plot, live
    "mavctl.batch": "batch",  # many vehicles at once as arrays
    "mavctl.campaign": "campaign",  # robustness campaigns
    "tools": "tools",  # flight logs: readers, replay, compare with the logged PID
    "mavctl.study": "study",  # the paper's study, its report, the tuning protocol
}


def _layer(module: str) -> str:
    if module in BASE:
        return "base"
    if module in IO:
        return "io"
    if module in LOADER:
        return "loader"
    if module in WIRE:
        return "wire"
    if module in FLAGS:
        return "flags"
    if module in COMMANDS:
        return "cli"
    for package, part in PARTS.items():
        if module == package or module.startswith(package + "."):
            return part
    # a new module outside every part: place it in a part's package or in one of the sets
    raise AssertionError(f"{module} belongs to no part of the layering")


# layer -> the layers it may import (its own always)
_EVERYWHERE = {"base", "loader"}
_CORE = _EVERYWHERE | {"io", "wire", "control", "link"}
ALLOWED = {
    "base": {"base"},
    "loader": {"base", "loader"},
    "io": {"base", "io", "wire"},
    "flags": _EVERYWHERE | {"wire", "flags"},
    "wire": _EVERYWHERE | {"wire"},
    "control": _EVERYWHERE | {"control"},
    "link": _EVERYWHERE | {"wire", "control", "link"},
    "plant": _EVERYWHERE | {"io", "wire", "flags", "plant"},
    "run": _CORE | {"plant", "run"},
    "recording": _CORE | {"recording"},
    "batch": _CORE | {"plant", "run", "batch"},
    "campaign": _CORE | {"plant", "run", "batch", "campaign"},
    "tools": _CORE | {"plant", "run", "tools"},
    "study": _CORE | {"plant", "run", "batch", "tools", "study"},
    "cli": set(PARTS.values()) | _CORE | {"flags", "cli"},
}


# Arrows that break the layering today, each with what removing it takes. An arrow listed
# here that no longer exists fails the test too, so the list only shrinks.
KNOWN: dict[tuple[str, str], str] = {}


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    me = _module_name(path)
    package = me if path.name == "__init__.py" else me.rpartition(".")[0]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                target = ".".join([*base, node.module] if node.module else base)
            else:
                target = node.module or ""
            # `from a.b import c`: the module a.b.c when c is one, else a.b (resolved later)
            out += [(node.lineno, f"{target}.{a.name}") for a in node.names]
    return out


def _project(target: str, modules: set[str]) -> str | None:
    """The project module ``target`` names (a module, or a name inside one), if any."""
    while target:
        if target in modules:
            return target
        target = target.rpartition(".")[0]
    return None


def arrows() -> dict[tuple[str, str], list[str]]:
    files = [p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")]
    modules = {_module_name(p) for p in files}
    found: dict[tuple[str, str], list[str]] = {}
    for path in files:
        me = _module_name(path)
        for line, target in _imports(path):
            other = _project(target, modules)
            if other is None or other == me:
                continue
            a, b = _layer(me), _layer(other)
            if b not in ALLOWED[a]:
                where = f"{path.relative_to(ROOT)}:{line}"
                found.setdefault((me, other), []).append(where)
    return found


def test_no_arrow_breaks_the_layering() -> None:
    found = arrows()
    new = {k: v for k, v in found.items() if k not in KNOWN}
    lines = [
        f"{a} ({_layer(a)}) -> {b} ({_layer(b)}) at {', '.join(w)}"
        for (a, b), w in sorted(new.items())
    ]
    assert not lines, "arrows the layering forbids:\n" + "\n".join(lines)


def test_the_known_debts_still_exist() -> None:
    gone = sorted(set(KNOWN) - set(arrows()))
    assert not gone, f"paid debts: remove them from KNOWN: {gone}"


@pytest.mark.parametrize("module", sorted(BASE))
def test_the_base_imports_no_third_party_io(module: str) -> None:
    path = ROOT / (module.replace(".", "/") + ".py")
    if not path.is_file():
        path = ROOT / module.replace(".", "/") / "__init__.py"
    names = {t.split(".")[0] for _, t in _imports(path)}
    assert not names & {"asyncio", "socket", "pymavlink", "mcap", "matplotlib"}, names
