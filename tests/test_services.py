"""The plant's ground-station services, sans I/O: parameters, missions, MAVFTP, commands,
modes, MAVLink 1 and setpoints stamped in another clock."""

from __future__ import annotations

from typing import Any

from pymavlink.dialects.v10 import common as mavlink1

from mavctl.link import codec
from sitl_plant.scenario import load_scenario
from sitl_plant.services import MODE_OFFBOARD, MODE_STABILIZED
from sitl_plant.vehicle import Vehicle, VehicleConfig, plant_params_for

GCS = codec.Encoder(255, 190)


def vehicle(timing: str = "realtime", **kw: Any) -> Vehicle:
    sc = load_scenario("paper-nominal")
    cfg = VehicleConfig(timing=timing, ground_services=True, **kw)
    return Vehicle(sc, plant_params_for(sc), cfg)


def send(v: Vehicle, msg: codec.Message, enc: codec.Encoder = GCS) -> list[codec.Received]:
    out = v.on_datagram(enc.encode(msg), 0.0)
    dec = codec.Decoder()
    return [r for d in out for r in dec.feed(d)]


def raw(name: str, **f: Any) -> codec.RawMessage:
    return codec.raw_message(name, target_system=1, target_component=1, **f)


def _param_value(msg: Any) -> dict[str, Any]:
    """PARAM_VALUE's wire fields (the codec decodes it typed, for the bridge's side)."""
    if isinstance(msg, codec.ParamValue):
        return {
            "param_id": msg.param_id,
            "param_value": msg.value,
            "param_type": msg.param_type,
            "param_count": msg.param_count,
            "param_index": msg.param_index,
        }
    return codec.raw_fields("PARAM_VALUE", msg)


def values(rx: list[codec.Received]) -> list[dict[str, Any]]:
    pid = codec.message_id_of("PARAM_VALUE")
    return [_param_value(r.msg) for r in rx if r.msgid == pid]


def test_parameter_list_read_and_set_drive_the_plant() -> None:
    v = vehicle()
    assert v.services is not None
    listed = values(send(v, raw("PARAM_REQUEST_LIST")))
    n = len(v.services.params)
    assert [p["param_index"] for p in listed] == list(range(n))
    assert all(p["param_count"] == n and p["param_type"] == 9 for p in listed)
    by_name = {p["param_id"]: p["param_value"] for p in listed}
    assert by_name["FS_TIMEOUT_S"] == v.config.failsafe_timeout_s
    (read,) = values(send(v, raw("PARAM_REQUEST_READ", param_id="RATE_BW_Y", param_index=-1)))
    assert read["param_value"] == v.config.rate_loop_bandwidth_rad_s[2]
    (echo,) = values(send(v, raw("PARAM_SET", param_id="FS_TIMEOUT_S", param_value=1.5)))
    assert echo["param_value"] == 1.5 and v.config.failsafe_timeout_s == 1.5
    send(v, raw("PARAM_SET", param_id="SR_ATT_HZ", param_value=200.0))
    assert v.period_us == 5000  # the stream rate really changed
    # refused writes answer the value that holds, with the reason
    rx = send(v, raw("PARAM_SET", param_id="FRAME_MASS_KG", param_value=9.0))
    assert values(rx)[0]["param_value"] == v.params.airframe.mass_kg
    assert any(isinstance(r.msg, codec.Statustext) and "read-only" in r.msg.text for r in rx)
    rx = send(v, raw("PARAM_SET", param_id="RATE_BW_R", param_value=float("nan")))
    assert values(rx)[0]["param_value"] == 40.0 and v.services.params.refused == 2


def test_empty_mission_fence_rally_and_mavftp_nak() -> None:
    v = vehicle()
    for mission_type in (0, 1, 2):  # mission, fence, rally
        (count,) = send(v, raw("MISSION_REQUEST_LIST", mission_type=mission_type))
        f = codec.raw_fields("MISSION_COUNT", count.msg)  # type: ignore[arg-type]
        assert f["count"] == 0 and f["mission_type"] == mission_type
        assert (f["target_system"], f["target_component"]) == (255, 190)
    req = bytes((7, 0, 0, 4, 0, 0, 0, 0)) + bytes(4) + b"@PARAM/param.pck"
    (nak,) = send(v, raw("FILE_TRANSFER_PROTOCOL", payload=req))
    p = bytes(codec.raw_fields("FILE_TRANSFER_PROTOCOL", nak.msg)["payload"])  # type: ignore[arg-type]
    assert (p[0], p[3], p[4], p[5], p[12]) == (8, 129, 1, 4, 10)  # seq+1, NAK, FileNotFound


def test_versions_home_sys_status_command_int_and_modes() -> None:
    v = vehicle()
    assert v.services is not None
    rx = send(v, raw("COMMAND_INT", command=512, param1=148.0))  # REQUEST_MESSAGE
    assert [codec.message_name(r.msgid) for r in rx] == ["AUTOPILOT_VERSION", "COMMAND_ACK"]
    assert rx[1].msg == codec.CommandAck(512, codec.MAV_RESULT_ACCEPTED, 255, 190)
    rx = send(v, codec.CommandLong(410, (0.0,) * 7))  # GET_HOME_POSITION
    assert codec.message_name(rx[0].msgid) == "HOME_POSITION"
    rx = send(v, codec.CommandLong(176, (1.0, 7.0, 0.0, 0.0, 0.0, 0.0, 0.0)))
    assert v.services.mode == MODE_STABILIZED and rx[-1].msg.result == 0  # type: ignore[union-attr]
    rx = send(v, codec.CommandLong(176, (1.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0)))  # POSCTL
    assert rx[-1].msg.result == codec.MAV_RESULT_DENIED and v.services.holding  # type: ignore[union-attr]
    rx = send(v, codec.CommandLong(999, (0.0,) * 7))
    assert rx[-1].msg.result == codec.MAV_RESULT_UNSUPPORTED  # type: ignore[union-attr]
    out = [r for d in v.advance_to(1.0) for r in codec.Decoder().feed(d)]
    (hb,) = [r.msg for r in out if isinstance(r.msg, codec.Heartbeat)]
    assert hb.custom_mode == MODE_STABILIZED << 16
    assert any(codec.message_name(r.msgid) == "SYS_STATUS" for r in out)
    # REQUEST_DATA_STREAM raises a rate, never lowers the control stream
    send(v, raw("REQUEST_DATA_STREAM", req_stream_id=10, req_message_rate=2, start_stop=1))
    assert v.period_us == round(1e6 / 50.0)
    send(v, raw("REQUEST_DATA_STREAM", req_stream_id=10, req_message_rate=100, start_stop=1))
    assert v.period_us == 10_000


def test_levelling_hold_ignores_setpoints_offboard_flies_them() -> None:
    v = vehicle(boot_mode=MODE_STABILIZED)
    assert v.services is not None
    send(v, codec.CommandLong(codec.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,) + (0.0,) * 6))
    roll_rate = codec.SetAttitudeTarget(0, (1.0, 0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 0.5, 128)
    for k in range(1, 21):
        send(v, roll_rate)
        v.advance_to(k * 0.02)
    assert abs(v.state.rate_frd_rad_s[0]) < 0.05  # held level
    v.services.mode = MODE_OFFBOARD
    for k in range(21, 41):
        send(v, roll_rate)
        v.advance_to(k * 0.02)
    assert abs(v.state.rate_frd_rad_s[0] - 1.0) < 0.1  # the commanded roll rate


def test_setpoints_in_another_clock_are_taken_in_order() -> None:
    v = vehicle()
    mavsdk = codec.Encoder(245, 190)
    send(v, codec.CommandLong(codec.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,) + (0.0,) * 6), mavsdk)
    host_ms = 7_200_000  # two hours of host uptime; the vehicle has just booted
    for k in range(1, 11):
        msg = codec.SetAttitudeTarget(host_ms + 20 * k, (1.0, 0, 0, 0), (0.5, 0, 0), 0.5, 128)
        send(v, msg, mavsdk)
        v.advance_to(k * 0.02)
    assert v.stats.commands == 10 and v.link.future_commands == 0
    send(v, codec.SetAttitudeTarget(host_ms, (1.0, 0, 0, 0), (0.0, 0, 0), 0.5, 128), mavsdk)
    assert v.link.stale_commands == 1 and v.stats.commands == 10  # reordered: refused


def test_mavlink1_heartbeat_is_decoded() -> None:
    mav = mavlink1.MAVLink(None, srcSystem=255, srcComponent=190)
    frame = mav.heartbeat_encode(6, 8, 0, 0, 4, 3).pack(mav)
    dec = codec.Decoder()
    (rx,) = dec.feed(frame)
    assert isinstance(rx.msg, codec.Heartbeat) and (rx.sysid, rx.compid) == (255, 190)
    assert dec.stats.mavlink1 == 1
    bad = bytearray(frame)
    bad[-1] ^= 0xFF
    assert dec.feed(bytes(bad)) == [] and dec.stats.mavlink1 == 2  # counted, not decoded
