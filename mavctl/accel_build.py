"""``mavctl accel build|status|clear``: make, check and remove the compiled hot path.

The build compiles the modules ``mavctl.accel`` lists with mypyc into a folder of the cache,
then flies ``mavctl.run.fingerprint.build_check`` in two child processes, one from the
sources and one on the build, and marks the build verified only when every run is
bit-identical. ``mavctl.accel`` loads a verified build; this module is the command side of
it.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import time
from pathlib import Path

from mavctl.accel import (
    CFLAGS,
    DIR_ENV,
    HOT_MODULES,
    MANIFEST,
    PURE_ENV,
    ROOT,
    AccelError,
    build_key,
    cache_root,
    read_manifest,
    state,
)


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


def _fingerprint_in_child(pure: bool, folder: Path | None) -> dict[str, str]:
    env = dict(os.environ)
    env.pop(PURE_ENV, None)
    if pure:
        env[PURE_ENV] = "1"
    if folder is not None:
        env[DIR_ENV] = str(folder)
    code = (
        "import json, mavctl.accel as a; s = a.install(); "
        "from mavctl.run.fingerprint import build_check; "
        "print(json.dumps({'active': s.active, 'reason': s.reason, 'fp': build_check()}))"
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
                ROOT / package,
                work / package,
                ignore=shutil.ignore_patterns("__pycache__", "*.so", "*.pyd"),
            )
        if (ROOT / "pyproject.toml").is_file():
            shutil.copy2(ROOT / "pyproject.toml", work / "pyproject.toml")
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
            "tree": str(ROOT),  # the checkout that built it (``accel clear`` removes only its own)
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
        manifest = read_manifest(child) or {}
        if every_tree or manifest.get("tree") == str(ROOT):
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
            print(f"accel: removed {removed} build(s) of {ROOT} from {cache_root()}{other}")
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
