"""The wire contract: one set of numbers for both ends, the full scale checked at the
handshake (the vehicle states it in its TQ_FS_* parameters; the bridge refuses another)."""

from __future__ import annotations

import asyncio
import dataclasses
import re

import pytest

from mavctl.errors import PeerError
from mavctl.exitcodes import ExitCode
from mavctl.link import codec, contract
from mavctl.link.session import CHECKING, CONFIGURING, DONE, SessionConfig
from mavctl.run.loop import run_inprocess
from mavctl.run.runner import RunSpec, make_session
from sitl_plant.params_table import build_specs
from sitl_plant.scenario import load_scenario
from sitl_plant.vehicle import Vehicle, VehicleConfig, plant_params_for

VEH = codec.Encoder(1, 1)


def _spec(full_scale: tuple[float, float, float] = contract.TORQUE_FULL_SCALE_NM) -> RunSpec:
    scenario = dataclasses.replace(load_scenario("paper-nominal"), duration_s=0.3)
    return RunSpec(scenario, torque_full_scale_nm=full_scale)


def _vehicle(spec: RunSpec, full_scale: tuple[float, float, float]) -> Vehicle:
    """The bundled plant as ``sitl-plant`` runs it: with its parameter service."""
    config = VehicleConfig(timing="lockstep", torque_full_scale_nm=full_scale, ground_services=True)
    return Vehicle(spec.scenario, plant_params_for(spec.scenario), config)


def test_both_ends_default_to_the_contract() -> None:
    assert SessionConfig().torque_full_scale_nm == contract.TORQUE_FULL_SCALE_NM
    assert VehicleConfig().torque_full_scale_nm == contract.TORQUE_FULL_SCALE_NM
    assert SessionConfig().rate_loop_bandwidth_rad_s == contract.RATE_LOOP_BANDWIDTH_RAD_S
    assert VehicleConfig().rate_loop_bandwidth_rad_s == contract.RATE_LOOP_BANDWIDTH_RAD_S
    assert RunSpec(load_scenario("paper-nominal")).torque_full_scale_nm == (
        contract.TORQUE_FULL_SCALE_NM
    )
    names = {p.name for p in build_specs()}
    assert set(contract.FULL_SCALE_PARAMS) <= names


def test_a_matching_full_scale_flies_the_same_trajectory() -> None:
    spec = _spec()
    checked = run_inprocess(
        spec,
        session=make_session(spec, check_full_scale=True),
        vehicle=_vehicle(spec, contract.TORQUE_FULL_SCALE_NM),
    )
    plain = run_inprocess(spec)
    assert checked.session.failure is None and checked.session.error is None
    assert len(checked.session.trace.time_s) > 100
    assert checked.session.trace.torque_nm == plain.session.trace.torque_nm
    assert checked.session.trace.angle_rad == plain.session.trace.angle_rad
    assert any("torque full scale" in e for e in checked.session.stats.events)


def test_a_different_full_scale_is_refused_before_arming() -> None:
    spec = _spec()
    session = make_session(spec, check_full_scale=True)
    vehicle = _vehicle(spec, (5.0, 4.0, 5.0))
    with pytest.raises(contract.FullScaleMismatch) as caught:
        run_inprocess(spec, session=session, vehicle=vehicle)
    message = str(caught.value)
    assert "pitch 4 N·m (bridge 5)" in message and "roll" not in message
    assert isinstance(caught.value, PeerError)
    assert caught.value.exit_code is ExitCode.CONTRACT and int(ExitCode.CONTRACT) == 4
    assert session.state == DONE and session.error == message
    # nothing was flown: no interval requested, never armed, no sample answered
    assert len(session.trace.time_s) == 0 and session.stats.samples == 0
    assert not vehicle.armed and not session.stats.acks


def test_the_check_reads_the_parameters_and_resends_them() -> None:
    spec = _spec()
    s = make_session(spec, check_full_scale=True)
    d = codec.Decoder()
    s.start(0.0)
    out = [rx.msg for f in s.on_datagram(VEH.encode(codec.Heartbeat(2)), 0.0) for rx in d.feed(f)]
    assert s.state == CHECKING
    assert [m.param_id for m in out if isinstance(m, codec.ParamRequestRead)] == list(
        contract.FULL_SCALE_PARAMS
    )
    again = [rx.msg for f in s.handle_timer(s.next_timer() + 0.2) for rx in d.feed(f)]
    assert len([m for m in again if isinstance(m, codec.ParamRequestRead)]) == 3
    for name in contract.FULL_SCALE_PARAMS:
        s.on_datagram(VEH.encode(codec.ParamValue(name, 5.0)), 0.3)
    assert s.state == CONFIGURING and s.failure is None


def test_a_vehicle_that_never_states_its_full_scale_is_refused() -> None:
    spec = _spec()
    s = make_session(spec, check_full_scale=True)
    s.start(0.0)
    s.on_datagram(VEH.encode(codec.Heartbeat(2)), 0.0)
    s.on_datagram(VEH.encode(codec.ParamValue(contract.FULL_SCALE_PARAMS[0], 5.0)), 0.0)
    for _ in range(contract.FULL_SCALE_READS + 1):
        assert s.state == CHECKING
        s.handle_timer(s.next_timer() + 1.0)
    assert s.state == DONE and isinstance(s.failure, contract.FullScaleMismatch)
    assert "TQ_FS_P_NM, TQ_FS_Y_NM unanswered" in str(s.failure)


def test_other_outputs_are_not_checked() -> None:
    scenario = dataclasses.replace(load_scenario("paper-nominal"), duration_s=0.3)
    spec = RunSpec(scenario, output="motors")
    s = make_session(spec, check_full_scale=True)
    s.start(0.0)
    s.on_datagram(VEH.encode(codec.Heartbeat(2)), 0.0)
    assert s.state == CONFIGURING


@pytest.mark.udp
def test_over_udp_the_bridge_refuses_a_plant_with_another_full_scale() -> None:
    from mavctl.run.sitl import run_sitl

    spec = _spec((4.5, 4.5, 4.5))  # the plant process runs the contract's 5 N·m
    with pytest.raises(contract.FullScaleMismatch, match=re.escape("roll 5 N·m (bridge 4.5)")):
        asyncio.run(run_sitl(spec, timeout_s=60.0))
