"""Every command of the README's Commands section works from the base install.

A fresh virtual environment gets only ``pip install -e .`` (no extras), as the Quick start
says, and each command of the README's Commands block runs there in a fast variant, checked
for its exit status and its output. A command added to the README without a variant here
fails the test, so the README cannot promise what the base install does not do.

It runs once, in the sources pass of the suite (the compiled pass would run the same
processes again), and needs the package index pip uses (CI's is the machine's).
"""

from __future__ import annotations

import json
import os
import re
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.shared_logs import SOLO

ROOT = Path(__file__).resolve().parents[1]

pytestmark = [
    pytest.mark.slow,
    pytest.mark.udp,
    pytest.mark.skipif(
        os.environ.get("MAVCTL_PURE", "") in ("", "0"),
        reason="runs once per suite, in the sources pass (MAVCTL_PURE=1)",
    ),
]


def readme_commands() -> list[str]:
    """The program and subcommand of each line of the README's Commands code block."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text.split("## Commands", 1)[1]
    block = section.split("```sh", 1)[1].split("```", 1)[0]
    names = []
    for line in block.splitlines():
        words = line.split()
        if not words or words[0].startswith(("[", "#")):
            continue  # a continuation of the line above, or of its comment
        if words[0] == "mavctl":
            name = f"mavctl {words[1]}"
            # a flag written outside brackets names a variant ("mavctl sitl --timing ...")
            extra, depth = [], 0
            for w in words[2:]:
                if depth == 0 and w.startswith("--"):
                    extra.append(w)
                depth += w.count("[") - w.count("]")
            if words[1] == "sitl" and extra and not extra[0].startswith("--scenario"):
                name += " " + extra[0].split("=")[0]
        elif words[0] == "python":
            name = " ".join(words[:3])
        else:
            name = words[0]
        names.append(name)
    return names


# The fast variant of each README command (the key), written in that form below.
COVERED = {
    "mavctl sitl",
    "mavctl run",
    "mavctl paper",
    "mavctl tune",
    "mavctl log",
    "mavctl replay",
    "mavctl compare",
    "mavctl campaign",
    "mavctl recover",
    "mavctl controllers",
    "mavctl scenarios",
    "mavctl plot",
    "sitl-plant",
    "mavctl sitl --timing",
    "mavctl sitl --signing-passphrase",
    "python -m bench",
    "mavctl accel",
}


def test_every_readme_command_has_a_variant_here() -> None:
    missing = sorted(set(readme_commands()) - COVERED)
    assert not missing, f"README commands with no check here: {missing}"


@pytest.fixture(scope="module")
def base_env(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """A venv with only the base install; yields its bin folder."""
    venv = tmp_path_factory.mktemp("base-venv") / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
    pip = subprocess.run(
        [
            str(venv / "bin" / "pip"),
            "install",
            "-q",
            "--disable-pip-version-check",
            "-e",
            str(ROOT),
        ],
        capture_output=True,
        text=True,
        timeout=900,
    )
    if pip.returncode != 0:
        tail = (pip.stderr or pip.stdout).strip().splitlines()[-3:]
        pytest.fail("pip install -e . failed: " + " | ".join(tail))
    yield venv / "bin"  # pytest's temporary folders are cleaned up by pytest


def _run(
    bin_dir: Path, *args: str, cwd: Path, ok: tuple[int, ...] = (0,), timeout: float = 600
) -> subprocess.CompletedProcess[str]:
    exe = str(bin_dir / args[0]) if args[0] in ("mavctl", "sitl-plant", "python") else args[0]
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["MPLBACKEND"] = "Agg"
    proc = subprocess.run(
        [exe, *args[1:]], cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env
    )
    assert proc.returncode in ok, (
        f"{' '.join(args)} exited {proc.returncode}\nstdout: {proc.stdout[-1500:]}\n"
        f"stderr: {proc.stderr[-1500:]}"
    )
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    return proc


def _short_scenario(folder: Path) -> Path:
    path = folder / "short.toml"
    path.write_text(
        'name = "short"\nduration_s = 1.5\n[[reference]]\ntime_s = 0.3\nroll_deg = -10.0\n',
        encoding="utf-8",
    )
    return path


def test_the_readme_commands_run_from_the_base_install(base_env: Path, tmp_path: Path) -> None:
    b, w = base_env, tmp_path
    short = _short_scenario(w)

    # the main job, and a look at it
    out = _run(b, "mavctl", "sitl", "--out", str(w / "r1"), cwd=w).stdout
    assert "metrics:" in out and (w / "r1" / "run.mcap").is_file()
    metrics = json.loads((w / "r1" / "metrics.json").read_text())
    assert metrics["axes"]["roll"]["settling_time_s"] is not None
    _run(b, "mavctl", "plot", str(w / "r1"), cwd=w)
    assert (w / "r1" / "plot.png").stat().st_size > 10_000
    _run(b, "mavctl", "recover", str(w / "r1" / "run.mcap"), str(w / "fixed.mcap"), cwd=w)

    # through a faulty link in realtime: the exit status is the verdict's
    res = _run(
        b, "mavctl", "sitl", "--timing", "realtime", "--loss", "0.1", "--jitter-ms", "5",
        "--scenario", str(short), "--no-record", "--out", str(w / "r2"), cwd=w, ok=(0, 3),
    )  # fmt: skip
    rec = json.loads((w / "r2" / "metrics.json").read_text())
    verdict = rec.get("judgement", {}).get("verdict")
    if verdict is not None:
        assert (res.returncode == 3) == (verdict == "failed"), (res.returncode, verdict)
    _run(
        b, "mavctl", "sitl", "--signing-passphrase", "correct horse", "--scenario", str(short),
        "--no-record", "--out", str(w / "r3"), cwd=w,
    )  # fmt: skip

    # the bundled plant alone, flown by `mavctl run`
    with subprocess.Popen(
        [str(b / "sitl-plant"), "--listen", "127.0.0.1:0", "--scenario", str(short),
         "--timing", "realtime"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=w,
    ) as plant:  # fmt: skip
        try:
            assert plant.stdout is not None
            line = plant.stdout.readline()
            m = re.search(r"listening on (\S+)", line)
            assert m, line
            _run(
                b, "mavctl", "run", "--connect", m.group(1), "--scenario", str(short),
                "--out", str(w / "r4"), cwd=w, ok=(0, 3),
            )  # fmt: skip
        finally:
            plant.terminate()
            plant.communicate(timeout=30)

    # the study, reduced to one run
    _run(
        b, "mavctl", "paper", "--out", str(w / "paper"), "--scenarios", "paper-nominal",
        "--controllers", "aqcsm", "--jobs", "1", "--no-progress", cwd=w, ok=(0, 3),
    )  # fmt: skip
    assert (w / "paper" / "report.html").is_file()

    # the fair tuning protocol at its smallest budget (two evaluations of three flights)
    _run(b, "mavctl", "tune", "smc", "--budget", "6", "--out", str(w / "tune.json"), cwd=w)
    tuned = json.loads((w / "tune.json").read_text())["controllers"]["smc"]
    assert tuned["flights"] == 6 and tuned["command"] == "mavctl tune smc --budget 6 --seed 1"

    # flight logs: the tlog of the first run is a log like any other
    tlog = w / "r1" / "traffic.tlog"
    assert "tlog" in _run(b, "mavctl", "log", "info", str(tlog), cwd=w).stdout
    _run(b, "mavctl", "log", "manoeuvres", str(tlog), cwd=w)
    _run(b, "mavctl", "log", "export", str(tlog), "--to", "csv", "--out", str(w / "csv"), cwd=w)
    assert list((w / "csv").glob("*.csv"))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sink:
        sink.bind(("127.0.0.1", 0))
        sink.settimeout(0.0)
        port = sink.getsockname()[1]
        _run(
            b, "mavctl", "replay", str(tlog), "--connect", f"127.0.0.1:{port}", "--speed", "0",
            "--duration", "1", "--quiet", cwd=w,
        )  # fmt: skip
        assert sink.recv(65535)  # at least one datagram arrived
    if SOLO.is_file():
        _run(
            b, "mavctl", "compare", str(SOLO), "--manoeuvre", "1", "--controllers", "aqcsm",
            "--transport", "inprocess", "--out", str(w / "cmp"), cwd=w, ok=(0, 3),
        )  # fmt: skip
        assert (w / "cmp" / "report.md").is_file()

    # a campaign of two samples, with its figures
    spec = w / "tiny.toml"
    spec.write_text(
        'name = "tiny"\nscenario = "paper-nominal"\ncontrollers = ["aqcsm"]\nsamples = 2\n'
        'seed = 1\n[vary.payload_kg]\ndistribution = "uniform"\nlow = 0.0\n'
        "high = 0.3\n",
        encoding="utf-8",
    )
    # (a payload up to 0.3 kg: both runs are judged ok, so the command exits 0)
    _run(b, "mavctl", "campaign", str(spec), "--out", str(w / "camp"), "--workers", "1", cwd=w)
    assert list((w / "camp").glob("*.png")), sorted(p.name for p in (w / "camp").iterdir())

    # listings
    assert "aqcsm" in _run(b, "mavctl", "controllers", cwd=w).stdout
    assert "ATC_RAT_RLL_P" in _run(b, "mavctl", "controllers", "--options", "pid", cwd=w).stdout
    assert "paper-nominal" in _run(b, "mavctl", "scenarios", cwd=w).stdout
    shown = _run(b, "mavctl", "scenarios", "--show", "paper-disturbance", cwd=w).stdout
    assert "[[disturbance]]" in shown

    # the optional parts say what they need
    assert "compiled hot path" in _run(b, "mavctl", "accel", "status", cwd=w).stdout
    res = _run(b, "mavctl", "accel", "build", cwd=w, ok=(1, 2))
    assert "pip install" in res.stderr
    res = _run(b, "python", "-m", "bench", "--quick", "--only", "controllers", "--out",
               str(w / "bench.json"), cwd=ROOT)  # fmt: skip
    assert "controller update" in res.stdout


def test_a_closed_stdout_ends_a_listing_quietly(base_env: Path) -> None:
    read_end, write_end = os.pipe()
    os.close(read_end)  # the reader is gone before the first line, as `| head -0` would be
    try:
        proc = subprocess.run(
            [str(base_env / "mavctl"), "scenarios"],
            stdout=write_end,
            stderr=subprocess.PIPE,
            text=True,
            timeout=120,
        )
    finally:
        os.close(write_end)
    assert proc.returncode == 0
    assert proc.stderr == ""
