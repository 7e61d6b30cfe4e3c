"""The optional compiled hot path is used only when it matches the sources exactly."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from mavctl import accel, accel_build
from mavctl.run.fingerprint import BUILD_CHECK_GRID, build_check


def _state_in_child(cache: Path, **env: str) -> dict[str, object]:
    full = {k: v for k, v in os.environ.items() if k != accel.PURE_ENV}
    full[accel.DIR_ENV] = str(cache)
    full.update(env)
    code = "import json, mavctl.accel as a; print(json.dumps(a.state().as_dict()))"
    out = subprocess.run(
        [sys.executable, "-c", code], env=full, capture_output=True, text=True, check=True
    )
    return dict(json.loads(out.stdout))


def _fake_build(cache: Path, key: str, verified: bool = True) -> Path:
    folder = cache / key
    folder.mkdir(parents=True)
    files = {}
    for module in accel.HOT_MODULES:  # empty files: never loaded unless the key matches
        rel = Path(*module.split(".")).with_suffix(".so")
        (folder / rel).parent.mkdir(parents=True, exist_ok=True)
        (folder / rel).write_bytes(b"")
        files[module] = str(rel)
    manifest = {"key": key, "files": files, "verified": verified}
    (folder / accel.MANIFEST).write_text(json.dumps(manifest))
    return folder


def test_no_build_runs_the_sources(tmp_path: Path) -> None:
    s = _state_in_child(tmp_path)
    assert s["active"] is False and "no build" in str(s["reason"])
    assert s["key"] == accel.build_key()


def test_a_build_for_other_sources_is_never_loaded(tmp_path: Path) -> None:
    _fake_build(tmp_path, "0" * 24)  # a stale key: sources edited since
    s = _state_in_child(tmp_path)
    assert s["active"] is False


def test_an_unverified_build_is_never_loaded(tmp_path: Path) -> None:
    _fake_build(tmp_path, accel.build_key(), verified=False)
    s = _state_in_child(tmp_path)
    assert s["active"] is False and "no build" in str(s["reason"])


def test_pure_env_wins_over_a_matching_build(tmp_path: Path) -> None:
    _fake_build(tmp_path, accel.build_key())
    s = _state_in_child(tmp_path, MAVCTL_PURE="1")
    assert s["active"] is False and accel.PURE_ENV in str(s["reason"])


def test_the_key_follows_every_compiled_source(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    before = accel.build_key()
    original = accel.source_path
    edited = tmp_path / "session.py"
    edited.write_bytes(original("mavctl.link.session").read_bytes() + b"\n# edited\n")
    monkeypatch.setattr(
        accel,
        "source_path",
        lambda m: edited if m == "mavctl.link.session" else original(m),
    )
    assert accel.build_key() != before


def test_every_hot_module_has_a_source() -> None:
    for module in accel.HOT_MODULES:
        assert accel.source_path(module).is_file(), module


def test_fingerprint_is_repeatable() -> None:
    # the check a build must pass: equal fingerprints for equal code
    a, b = build_check(), build_check()
    assert a == b and len(a) == len(BUILD_CHECK_GRID) == 8


def test_accel_cli_status(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k != accel.PURE_ENV}
    env[accel.DIR_ENV] = str(tmp_path)
    out = subprocess.run(
        [sys.executable, "-m", "mavctl.cli", "accel", "status", "--json"],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    assert json.loads(out.stdout)["active"] is False


def test_clear_removes_only_this_checkouts_builds(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(accel.DIR_ENV, str(tmp_path))
    for name, tree in (("mine", str(accel.ROOT)), ("theirs", "/elsewhere/mavctl")):
        (tmp_path / name).mkdir()
        (tmp_path / name / accel.MANIFEST).write_text(json.dumps({"tree": tree}))
    assert accel_build.clear() == (1, 1)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["theirs"]
    assert accel_build.clear(every_tree=True) == (1, 0)
    assert list(tmp_path.iterdir()) == []


def test_importing_mavctl_installs_nothing() -> None:
    code = (
        "import sys, mavctl.run.loop, sitl_plant.vehicle, mavctl.accel as a; "
        "print(a._state is None, any(isinstance(f, a._Finder) for f in sys.meta_path))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["True", "False"]


def test_a_worker_installs_before_its_first_task(tmp_path: Path) -> None:
    code = (
        "import mavctl.workers as w, mavctl.accel as a; w.start_worker(); print(a.state().reason)"
    )
    env = {k: v for k, v in os.environ.items() if k != accel.PURE_ENV}
    env[accel.DIR_ENV] = str(tmp_path)
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    assert "no build for these sources" in out.stdout  # decided, by the worker's own call


def test_no_interpreted_class_extends_a_compiled_one() -> None:
    """mypyc's classes cannot be extended by interpreted ones ("interpreted classes cannot
    inherit from compiled"): a subclass of a class of a compiled module must live in a
    compiled module too, or the compiled build fails where the sources pass."""
    import importlib
    import inspect
    import pkgutil

    import mavctl
    import sitl_plant
    import tools

    hot = set(accel.HOT_MODULES)
    found = []
    for pkg in (mavctl, sitl_plant, tools):
        for info in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + "."):
            if info.name in hot or info.name.endswith(".__main__"):
                continue
            module = importlib.import_module(info.name)
            for name, cls in vars(module).items():
                if not inspect.isclass(cls) or cls.__module__ != info.name:
                    continue
                for base in cls.__mro__[1:]:
                    if base.__module__ in hot and not getattr(base, "_is_protocol", False):
                        found.append(
                            f"{info.name}.{name} extends {base.__module__}.{base.__name__}"
                        )
    assert not found, found
