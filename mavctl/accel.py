"""The optional compiled hot path: the same modules, built with mypyc.

The control step runs through a dozen small, fully typed, plain-float modules: the codec,
the bridge session, the controllers, the frames and mixers, and the plant (vehicle,
sensors, dynamics, integrator). ``mavctl accel build`` compiles exactly those source files
with mypyc (which ships with mypy) into a cache folder, checks that the compiled build
flies bit-for-bit the same trajectories as the interpreter, and from then on the entry
points (``mavctl``, ``sitl-plant``, ``python -m bench``, their worker processes) load the
compiled modules instead of the sources: each calls :func:`install` before it imports a hot
module (importing mavctl alone installs nothing). Nothing else changes: same code, same
results, about twice as fast.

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
import shutil
import subprocess
import sys
import sysconfig
import time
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
    "mavctl.control.base",
    "mavctl.control.aqcsm",
    "mavctl.control.smc",
    "mavctl.control.pid",
    "mavctl.link.codec",
    "mavctl.link.predict",
    "mavctl.link.session",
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
_ROOT = Path(__file__).resolve().parent.parent  # the folder holding mavctl/ and sitl_plant/


class AccelError(MavctlError):
    """The compiled build cannot be made or used; the message says why."""


def cache_root() -> Path:
    env = os.environ.get(DIR_ENV)
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "mavctl" / "accel"


def source_path(module: str) -> Path:
    return _ROOT.joinpath(*module.split(".")).with_suffix(".py")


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


def _read_manifest(folder: Path) -> dict[str, Any] | None:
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
    manifest = _read_manifest(folder)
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


# ---------------------------------------------------------------------------------------
# Building


def _have_mypyc() -> str:
    try:
        import mypy.version
        import mypyc  # noqa: F401
    except ImportError as exc:
        raise AccelError(
            "mypyc is not installed: pip install -e '.[accel]' (it comes with mypy)"
        ) from exc
    return str(mypy.version.__version__)


def _compile(work: Path, log: Path) -> None:
    """Run mypyc on the hot modules of the copy of the tree in ``work``."""
    files = [str(Path(*m.split(".")).with_suffix(".py")) for m in HOT_MODULES]
    env = dict(os.environ)
    env["CFLAGS"] = (env.get("CFLAGS", "") + " " + CFLAGS).strip()
    env[PURE_ENV] = "1"
    cmd = [sys.executable, "-m", "mypyc", *files]
    with log.open("w") as out:
        proc = subprocess.run(cmd, cwd=work, env=env, stdout=out, stderr=subprocess.STDOUT)
    if proc.returncode != 0:
        tail = log.read_text().strip().splitlines()[-5:]
        raise AccelError("mypyc failed: " + " | ".join(tail) + f" (full log: {log})")


def _collect(work: Path, dest: Path) -> dict[str, str]:
    """Copy the built extensions to ``dest``; module name -> relative path."""
    suffix = str(sysconfig.get_config_var("EXT_SUFFIX"))
    files: dict[str, str] = {}
    for so in sorted(work.rglob(f"*{suffix}")):
        rel = so.relative_to(work)
        if rel.parts[0] == "build":
            continue
        name = ".".join((*rel.parts[:-1], rel.name[: -len(suffix)]))
        target = dest / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(so, target)
        files[name] = str(rel)
    missing = [m for m in HOT_MODULES if m not in files]
    if missing:
        raise AccelError(f"mypyc built no extension for {', '.join(missing)}")
    return files


def fingerprint() -> dict[str, str]:
    """SHA-256 per run of a small grid of in-process lockstep runs (trace and final state).

    Covers every output mode and the three controller families on paper-nominal and on
    a run with sensor noise, a disturbance and a payload.
    """
    import tempfile

    from mavctl.run.loop import run_inprocess
    from mavctl.run.runner import RunSpec
    from sitl_plant.scenario import load_scenario

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "accel-check.toml"
        path.write_text(_NOISY)
        noisy = load_scenario(str(path))
    nominal = load_scenario("paper-nominal")
    grid = [
        (nominal, "aqcsm", "torque"),
        (nominal, "aqcsm", "motors"),
        (nominal, "aqcsm", "attitude-target"),
        (nominal, "smc", "torque"),
        (nominal, "pid", "motors"),
        (nominal, "aqcsm-tde", "torque"),
        (noisy, "aqcsm", "motors"),
        (noisy, "pid", "torque"),
    ]
    out: dict[str, str] = {}
    for scenario, controller, output in grid:
        r = run_inprocess(RunSpec(scenario, controller=controller, output=output))
        h = hashlib.sha256()
        trace = r.session.trace
        for name in ("time_s", "angle_rad", "rate_rad_s", "ref_rad", "torque_nm", "sigma", "alpha"):
            h.update(repr(getattr(trace, name)).encode())
        h.update(repr(r.vehicle.state).encode())
        h.update(json.dumps(_strip_wall(r.metrics), sort_keys=True, default=repr).encode())
        out[f"{scenario.name}/{controller}/{output}"] = h.hexdigest()
    return out


def _strip_wall(obj: Any) -> Any:
    """``obj`` without the figures that depend on the wall clock (rates, latencies)."""
    if isinstance(obj, dict):
        return {
            k: _strip_wall(v)
            for k, v in obj.items()
            if k not in ("wall_s", "realtime_factor", "achieved_rate_hz")
            and not str(k).startswith("latency_ms")
        }
    return obj


_NOISY = """
name = "accel-check"
description = "paper-nominal steps with sensor noise, a disturbance and a payload"
duration_s = 1.5

[[reference]]
time_s = 0.2
roll_deg = -10.0
pitch_deg = 10.0

[[reference]]
time_s = 0.6
yaw_deg = 170.0

[[disturbance]]
kind = "step"
start_s = 0.3
torque_nm = [0.2, -0.1, 0.05]

[plant]
payload_kg = 0.4

[sensors]
seed = 7
attitude_noise_deg = 0.05
gyro_noise_deg_s = 0.2
"""


def _fingerprint_in_child(pure: bool, folder: Path | None) -> dict[str, str]:
    env = dict(os.environ)
    env.pop(PURE_ENV, None)
    if pure:
        env[PURE_ENV] = "1"
    if folder is not None:
        env[DIR_ENV] = str(folder)
    code = (
        "import json, mavctl.accel as a; s = a.state(); "
        "print(json.dumps({'active': s.active, 'reason': s.reason, 'fp': a.fingerprint()}))"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=False
    )
    if proc.returncode != 0:
        last = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        raise AccelError(f"fingerprint run failed ({'pure' if pure else 'compiled'}): {last}")
    data = json.loads(proc.stdout.strip().splitlines()[-1])
    if data["active"] == pure:
        raise AccelError(
            f"fingerprint run: compiled build active={data['active']}: {data['reason']}"
        )
    return dict(data["fp"])


def build(quiet: bool = False) -> Path:
    """Compile the hot modules, verify them against the interpreter, and activate the build.

    Returns the build folder. Raises AccelError with a one-line reason.
    """
    import tempfile

    mypy_version = _have_mypyc()
    if shutil.which(os.environ.get("CC", "cc")) is None and shutil.which("gcc") is None:
        raise AccelError("no C compiler found (cc or gcc; mypyc needs one)")
    key = build_key()
    root = cache_root()
    folder = root / key

    def say(message: str) -> None:
        if not quiet:
            print(message, file=sys.stderr, flush=True)

    t0 = time.perf_counter()
    root.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="mavctl-accel-", dir=root) as tmp:
        work = Path(tmp) / "src"
        for package in ("mavctl", "sitl_plant"):
            shutil.copytree(
                _ROOT / package,
                work / package,
                ignore=shutil.ignore_patterns("__pycache__", "*.so", "*.pyd"),
            )
        if (_ROOT / "pyproject.toml").is_file():
            shutil.copy2(_ROOT / "pyproject.toml", work / "pyproject.toml")
        log = Path(tmp) / "mypyc.log"
        say(f"accel: compiling {len(HOT_MODULES)} modules with mypyc {mypy_version} ...")
        _compile(work, log)
        staging = Path(tmp) / "out"
        files = _collect(work, staging)
        manifest = {
            "key": key,
            "files": files,
            "mypy": mypy_version,
            "python": sys.version,
            "cflags": CFLAGS,
            "built_unix_s": time.time(),
            "tree": str(_ROOT),  # the checkout that built it (``accel clear`` removes only its own)
            "verified": False,
        }
        (staging / MANIFEST).write_text(json.dumps(manifest, indent=1))
        if folder.exists():
            shutil.rmtree(folder)
        shutil.move(str(staging), str(folder))
    say(f"accel: built in {time.perf_counter() - t0:.0f} s; checking it against the sources ...")
    # A manifest without "verified" is never loaded; the check loads it explicitly.
    manifest["verified"] = True
    (folder / MANIFEST).write_text(json.dumps(manifest, indent=1))
    try:
        pure = _fingerprint_in_child(True, root)
        compiled = _fingerprint_in_child(False, root)
    except AccelError:
        shutil.rmtree(folder, ignore_errors=True)
        raise
    differ = sorted(k for k in pure if pure[k] != compiled.get(k))
    if differ:
        shutil.rmtree(folder, ignore_errors=True)
        raise AccelError(
            f"the compiled build differs from the sources on {len(differ)} of {len(pure)} runs "
            f"({', '.join(differ)}); not activated"
        )
    manifest["fingerprint_runs"] = len(pure)
    (folder / MANIFEST).write_text(json.dumps(manifest, indent=1))
    say(f"accel: {len(pure)} fingerprint runs bit-identical; active in {folder}")
    return folder


def clear(*, every_tree: bool = False) -> tuple[int, int]:
    """Delete the builds this checkout made (every build with ``every_tree``).

    The cache folder is shared by every checkout of the user; a build records the tree that
    made it. Returns (removed, kept): kept counts the other checkouts' builds left alone."""
    root = cache_root()
    if not root.is_dir():
        return 0, 0
    removed = kept = 0
    for child in root.iterdir():
        if not child.is_dir():
            continue
        manifest = _read_manifest(child) or {}
        if every_tree or manifest.get("tree") == str(_ROOT):
            shutil.rmtree(child, ignore_errors=True)
            removed += 1
        else:
            kept += 1
    return removed, kept


def main(argv: list[str] | None = None) -> int:
    """``mavctl accel build|status|clear``."""
    import argparse

    parser = argparse.ArgumentParser(
        prog="mavctl accel",
        description=(
            "The optional compiled hot path: compile the per-step modules with mypyc "
            "(needs mypy and a C compiler: pip install -e '.[accel]'), verify them bit for "
            "bit against the sources, and use them from then on. MAVCTL_PURE=1 runs the "
            "sources regardless; editing a compiled module's source disables its build "
            "until the next build."
        ),
    )
    parser.add_argument("action", choices=("build", "status", "clear"))
    parser.add_argument("--json", action="store_true", help="status as JSON")
    parser.add_argument(
        "--all",
        action="store_true",
        help="clear: remove the builds of every checkout, not only this one's",
    )
    args = parser.parse_args(argv)
    try:
        if args.action == "build":
            build()
            return 0
        if args.action == "clear":
            removed, kept = clear(every_tree=args.all)
            other = f"; kept {kept} of other checkouts (--all removes them)" if kept else ""
            print(f"accel: removed {removed} build(s) of {_ROOT} from {cache_root()}{other}")
            return 0
    except AccelError as exc:
        print(f"mavctl accel: {exc}", file=sys.stderr)
        return 1
    s = state()
    if args.json:
        print(json.dumps(s.as_dict(), indent=1))
    else:
        print(f"compiled hot path: {'active' if s.active else 'not active'} ({s.reason})")
        print(f"build folder: {s.folder}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
