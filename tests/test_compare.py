"""Logged manoeuvres flown again on the plant: validation, fit, comparison, CLI errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sitl_plant.scenario import load_scenario
from sitl_plant.vehicle import plant_params_for
from tests.shared_logs import SOLO, needs
from tools.compare.command import main
from tools.compare.comparison import run_compare
from tools.compare.constants import PlantConstants, constants_from_json, default_constants
from tools.compare.simulation import simulate
from tools.compare.window import load_window
from tools.fit import BOUNDS, fit_plant
from tools.logtypes import FlightLog

needs_solo = needs(SOLO)


@needs_solo
def test_compare_two_controllers_inprocess(solo_log: FlightLog, tmp_path: Path) -> None:
    res = run_compare(solo_log, 1, tmp_path, controllers=("pid", "aqcsm"), transport="inprocess")
    rec = json.loads((tmp_path / "compare.json").read_text())
    for name in ("tracking_errors.png", "angles.png", "report.md", "scenario-command.toml"):
        assert (tmp_path / name).is_file()
    # the logged tracking is the manoeuvre finder's, on the same samples
    assert rec["logged"]["iae_deg_s"] == pytest.approx(
        rec["manoeuvre"]["tracking_iae_deg_s"], rel=1e-9
    )
    # plant validation: the log's own PID, given the command, reproduces the logged yaw
    val = rec["validation"]["before_fit"]
    assert val["command"]["rms_error_difference_deg"] < 1.5
    # the shaped demand shaped again lags: far worse
    assert (
        val["shaped"]["rms_error_difference_deg"] > 5 * val["command"]["rms_error_difference_deg"]
    )
    pid = rec["controllers"]["pid"]
    assert pid["reference"] == "command" and rec["controllers"]["aqcsm"]["reference"] == "shaped"
    assert pid["rms_difference_to_log_deg"] == pytest.approx(
        val["command"]["rms_error_difference_deg"], rel=1e-9
    )  # the compared pid run is the validation run
    run = res.runs["pid"]
    assert run.angle_rad[-1, 2] - run.angle_rad[0, 2] == pytest.approx(np.radians(81.7), abs=0.05)


@needs_solo
def test_udp_run_equals_inprocess_run(solo_log: FlightLog, tmp_path: Path) -> None:
    window = load_window(solo_log, 1)
    consts = default_constants(solo_log)
    udp = simulate(
        window,
        "aqcsm",
        consts,
        reference="shaped",
        transport="udp",
        scenario_path=tmp_path / "u.toml",
    )
    mem = simulate(
        window,
        "aqcsm",
        consts,
        reference="shaped",
        transport="inprocess",
        scenario_path=tmp_path / "m.toml",
    )
    assert udp.time_s.size == mem.time_s.size > 1900
    assert np.array_equal(udp.angle_rad, mem.angle_rad)
    assert np.array_equal(udp.torque_nm, mem.torque_nm)


@needs_solo
def test_fit_is_bounded_and_does_not_worsen(solo_log: FlightLog) -> None:
    window = load_window(solo_log, 1)
    res = fit_plant(
        window, default_constants(solo_log), rate_hz=400.0, output="motors", max_evaluations=6
    )
    assert res.evaluations <= 6
    assert res.rms_after_deg <= res.rms_before_deg
    for name in res.fitted:
        lo, hi = BOUNDS[name]
        assert lo <= getattr(res.constants, name) <= hi


def test_fitted_constants_reach_the_plant_through_the_scenario_file(tmp_path: Path) -> None:
    consts = PlantConstants(0.025, 0.02, 12.0, source="test")
    path = tmp_path / "compare.json"
    path.write_text(json.dumps({"fit": {"fitted": consts.to_dict()}}))
    back = constants_from_json(path, PlantConstants(0.016, 0.03, 7.0))
    assert (back.yaw_torque_per_thrust_m, back.motor_time_constant_s) == (0.025, 0.02)
    toml = tmp_path / "s.toml"
    toml.write_text(
        "duration_s = 1.0\n[plant.airframe]\nyaw_torque_per_thrust_m = 0.025\n"
        "motor_time_constant_s = 0.02\nmotor_max_thrust_n = 12.0\n"
    )
    af = plant_params_for(load_scenario(str(toml))).airframe
    assert (af.yaw_torque_per_thrust_m, af.motor_time_constant_s, af.motor_max_thrust_n) == (
        0.025,
        0.02,
        12.0,
    )


@needs_solo
def test_cli_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main([str(SOLO), "--manoeuvre", "9", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "no manoeuvre 9; there are 3" in err and err.count("\n") == 1
    junk = tmp_path / "x.BIN"
    junk.write_bytes(bytes(range(256)) * 4)
    assert main([str(junk), "--manoeuvre", "1", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    assert main([str(SOLO), "--manoeuvre", "1", "--out", str(tmp_path), "--plant", str(bad)]) == 2
    assert "no 'fit.fitted' or 'plant'" in capsys.readouterr().err
