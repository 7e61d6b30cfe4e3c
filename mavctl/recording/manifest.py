"""The run's manifest: what flew, with which code, dependencies and inputs, and how it ended."""

from __future__ import annotations

import hashlib
import json
import math
import os
import platform
import subprocess
import sys
import time
from dataclasses import fields, is_dataclass
from enum import Enum
from importlib import metadata
from pathlib import Path
from typing import Any

from mavctl import __version__

DEPENDENCIES = ("pymavlink", "numpy", "mcap", "zstandard", "lz4", "fastcrc", "foxglove-sdk")


def jsonable(value: Any) -> Any:
    """Dataclasses, tuples, enums and paths as plain JSON values (NaN and inf as null)."""
    if is_dataclass(value) and not isinstance(value, type):
        return {f.name: jsonable(getattr(value, f.name)) for f in fields(value)}
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, Enum):
        return jsonable(value.value)
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if value is None or isinstance(value, bool | int | str):
        return value
    return str(value)


def content_hash(value: Any) -> str:
    """sha256 of the canonical JSON of ``value``."""
    text = json.dumps(jsonable(value), sort_keys=True, separators=(",", ":"))
    return "sha256:" + hashlib.sha256(text.encode()).hexdigest()


def git_commit(path: Path | None = None) -> dict[str, Any] | None:
    """The commit (and whether the tree is dirty) of the checkout holding ``path``, if any."""
    where = path if path is not None else Path(__file__).resolve().parent
    try:
        head = subprocess.run(
            ["git", "-C", str(where), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            check=False,
        )
        if head.returncode != 0:
            return None
        status = subprocess.run(
            ["git", "-C", str(where), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=5,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return {
        "commit": head.stdout.strip(),
        "dirty": bool(status.stdout.strip()) if status.returncode == 0 else None,
    }


def dependency_versions() -> dict[str, str | None]:
    out: dict[str, str | None] = {}
    for name in DEPENDENCIES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def _scenario_file_hash(source: str) -> str | None:
    try:
        if source.startswith("bundled:"):
            from importlib import resources

            name = source.removeprefix("bundled:")
            data = (resources.files("sitl_plant") / "scenarios" / f"{name}.toml").read_bytes()
        else:
            data = Path(source).read_bytes()
    except (OSError, ValueError):
        return None
    return "sha256:" + hashlib.sha256(data).hexdigest()


def build_manifest(
    *,
    command: str,
    argv: list[str],
    spec: Any,
    session_config: Any = None,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The manifest of a run that is starting (``finish_manifest`` completes it)."""
    scenario = getattr(spec, "scenario", None)
    config = jsonable(spec)
    if isinstance(config, dict) and scenario is not None:
        config.pop("scenario", None)
    source = str(getattr(scenario, "source", ""))
    return {
        "format": "mavctl-run/1",
        "mavctl_version": __version__,
        "git": git_commit(),
        "python": {
            "version": platform.python_version(),
            "implementation": platform.python_implementation(),
            "executable": sys.executable,
        },
        "platform": platform.platform(),
        "dependencies": dependency_versions(),
        # the per-step modules compiled (mavctl accel) or run from source: same results
        "compiled_hot_path": _accel_state(),
        "command": command,
        "argv": list(argv),
        "cwd": os.getcwd(),
        "config": config,
        "config_hash": content_hash(config),
        "session": jsonable(session_config),
        "scenario": jsonable(scenario),
        "scenario_hash": content_hash(scenario),
        "scenario_source": source,
        "scenario_file_hash": _scenario_file_hash(source) if source else None,
        "seeds": {"sensor_noise": getattr(getattr(scenario, "sensors", None), "seed", None)},
        "started_utc": _utc_now(),
        "ended_utc": None,
        "status": "running",
        "exit_code": None,
        **(extra or {}),
    }


def _accel_state() -> dict[str, Any]:
    from mavctl import accel

    s = accel.state()
    return {"active": s.active, "key": s.key}


def finish_manifest(
    manifest: dict[str, Any],
    *,
    status: str,
    exit_code: int,
    recording: dict[str, Any] | None = None,
    error: str | None = None,
) -> dict[str, Any]:
    manifest = dict(manifest)
    manifest.update(ended_utc=_utc_now(), status=status, exit_code=exit_code)
    if recording is not None:
        manifest["recording"] = recording
    if error is not None:
        manifest["error"] = error
    return manifest


def _utc_now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
