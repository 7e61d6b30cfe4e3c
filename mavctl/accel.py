"""The optional compiled hot path: the same modules, built with mypyc.

The control step runs through a dozen small, fully typed, plain-float modules: the codec,
the link session and the control loop, the controllers, the frames and mixers, and the
plant (vehicle, sensors, dynamics, integrator). ``mavctl accel build`` compiles exactly
those source files with mypyc (which ships with mypy) into a cache folder, checks that the
compiled build flies bit-for-bit the same trajectories as the interpreter, and from then
on the entry points (``mavctl``, ``sitl-plant``, ``python -m bench``, their worker
processes) load the compiled modules instead of the sources: each calls :func:`install`
before it imports a hot module (importing mavctl alone installs nothing). Nothing else
changes: same code, same results, about twice as fast.

Safety rules:

* The build is keyed by a hash of the compiled modules' sources and the interpreter: edit
  one of those files and the build no longer matches, so the sources run again (until the
  next ``mavctl accel build``). A stale build is never loaded.
* ``MAVCTL_PURE=1`` in the environment always runs the sources.
* The C compiler is told ``-ffp-contract=off``: no fused multiply-add, so float results
  stay those of the interpreter on every platform. The build refuses to activate when its
  fingerprint run differs from the interpreter's.
* The build folder is ``$MAVCTL_ACCEL_DIR`` or ``~/.cache/mavctl/accel``; the project tree
  is never written to.
"""

from __future__ import annotations

import hashlib
import importlib.machinery
import importlib.util
import json
import os
import sys
import sysconfig
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

from mavctl.errors import MavctlError

# The modules compiled, in dependency order. Each is plain typed Python that mypyc
# compiles unchanged; the list is the whole per-step path of the in-process loop.
HOT_MODULES: tuple[str, ...] = (
    "mavctl.frames",
    "mavctl.airframe",
    "mavctl.trace",
    "mavctl.control.base",
    "mavctl.control.aqcsm",
    "mavctl.control.smc",
    "mavctl.control.pid",
    "mavctl.link.codec",
    "mavctl.link.predict",
    "mavctl.link.session",
    "mavctl.run.control_loop",
    "mavctl.run.loop",
    "sitl_plant.dynamics",
    "sitl_plant.integrator",
    "sitl_plant.sensors",
    "sitl_plant.vehicle",
)
PURE_ENV = "MAVCTL_PURE"
DIR_ENV = "MAVCTL_ACCEL_DIR"
CFLAGS = "-ffp-contract=off"
MANIFEST = "manifest.json"
ROOT = Path(__file__).resolve().parent.parent  # the folder holding mavctl/ and sitl_plant/


class AccelError(MavctlError):
    """The compiled build cannot be made or used; the message says why."""


def cache_root() -> Path:
    env = os.environ.get(DIR_ENV)
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "mavctl" / "accel"


def source_path(module: str) -> Path:
    return ROOT.joinpath(*module.split(".")).with_suffix(".py")


def build_key() -> str:
    """Hash of the interpreter and of every compiled module's source."""
    h = hashlib.sha256()
    h.update(sys.version.encode())
    h.update(str(sysconfig.get_config_var("EXT_SUFFIX")).encode())
    h.update(CFLAGS.encode())
    for module in HOT_MODULES:
        h.update(module.encode())
        h.update(source_path(module).read_bytes())
    return h.hexdigest()[:24]


@dataclass(frozen=True, slots=True)
class State:
    """What :func:`install` did about the compiled build."""

    active: bool
    reason: str  # why it is (not) active, one line
    folder: str
    key: str
    modules: tuple[str, ...] = ()

    def as_dict(self) -> dict[str, Any]:
        return {
            "active": self.active,
            "reason": self.reason,
            "folder": self.folder,
            "key": self.key,
            "modules": list(self.modules),
        }


class _Finder:
    """Serves the compiled extension of each hot module (and mypyc's runtime library)."""

    def __init__(self, files: dict[str, Path]) -> None:
        self.files = files

    def find_spec(
        self,
        fullname: str,
        path: Sequence[str] | None,
        target: ModuleType | None = None,
    ) -> importlib.machinery.ModuleSpec | None:
        file = self.files.get(fullname)
        if file is None:
            return None
        loader = importlib.machinery.ExtensionFileLoader(fullname, str(file))
        return importlib.util.spec_from_file_location(fullname, str(file), loader=loader)


_state: State | None = None


def state() -> State:
    """Whether the compiled build is in use in this process (and why)."""
    return _state if _state is not None else install()


def read_manifest(folder: Path) -> dict[str, Any] | None:
    try:
        data = json.loads((folder / MANIFEST).read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def install() -> State:
    """Put the compiled build in front of the sources if it matches them (idempotent).

    Called by the entry points (``mavctl.cli``, ``sitl_plant.cli``, ``bench``) and the
    worker processes they start, before any hot module is imported. Never raises: any
    problem leaves the sources in use and says why in :func:`state`.
    """
    global _state
    if _state is not None:
        return _state
    root = cache_root()
    try:
        key = build_key()
    except OSError as exc:  # a source file is not readable: run what imports
        _state = State(False, f"sources unreadable ({exc})", str(root), "")
        return _state
    folder = root / key
    if os.environ.get(PURE_ENV, "") not in ("", "0"):
        _state = State(False, f"{PURE_ENV} is set", str(folder), key)
        return _state
    manifest = read_manifest(folder)
    if manifest is None or not manifest.get("verified"):
        _state = State(False, "no build for these sources (mavctl accel build)", str(folder), key)
        return _state
    files = {name: folder / rel for name, rel in dict(manifest["files"]).items()}
    if any(name in sys.modules for name in HOT_MODULES) or not all(
        f.is_file() for f in files.values()
    ):
        _state = State(False, "build incomplete or imported too late", str(folder), key)
        return _state
    sys.meta_path.insert(0, _Finder(files))
    _state = State(True, "compiled build in use", str(folder), key, HOT_MODULES)
    return _state
