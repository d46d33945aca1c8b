"""SITL autopilot: mission protocol, AUTO, guided points, arming, EKF origin (pure surface +
the kinematic flight model; no sockets)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion import frames
from sitl.fake_vehicle import KinematicFlight
from sitl.l1_guidance import l1_reference_point, l1_roll_target
from sitl.mavlink_surface import (
    MODE_AUTO, MODE_FBWA, MODE_GUIDED, MODE_RTL, AutopilotSurface, SurfaceConfig, VehicleState, mavlink,
)
from sitl.waypoints import MissionItem, check_item, waypoint_reached

ORIGIN = (47.397742, 8.545594, 0.0)
LINK = ("127.0.0.1", 14550)
RATE_HZ = 50
#: mission ENU points (m): home, then four waypoints (relative altitudes)
POINTS = [(0.0, 0.0, 0.0), (400.0, 300.0, 100.0), (-300.0, 600.0, 120.0), (-500.0, -100.0, 100.0),
          (200.0, -400.0, 90.0)]


def _gcs():
    return mavlink.MAVLink(None, srcSystem=255, srcComponent=190)


class _Rig:
    """A surface with the kinematic aircraft flying at 100 m (ENU) and a GCS link."""

    def __init__(self, **cfg):
        self.ap = AutopilotSurface(SurfaceConfig(sysid=1, armed=True, **cfg))
        self.fl = KinematicFlight((0.0, 0.0, 100.0), 0.0, 25.0, 1.0 / RATE_HZ, 0)
        self.g = _gcs()
        self.k = 0
        self.ap.tick(0, self.fl.state())

    @property
    def now_us(self) -> int:
        return self.k * 1_000_000 // RATE_HZ

    def feed(self, msg):
        return self.ap.handle_datagram(bytes(msg.pack(self.g)), self.now_us, link=LINK)

    def fly(self, seconds: float, each=None) -> list:
        out = []
        for _ in range(int(seconds * RATE_HZ)):
            self.k += 1
            st = self.fl.state()
            out.extend(self.ap.tick(self.now_us, st))
            self.fl.step(self.ap.nav_target(st))
            if each is not None:
                each(st)
        return out


def _item(g, seq, p, frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, cmd=mavlink.MAV_CMD_NAV_WAYPOINT):
    lat, lon, _ = frames.enu_to_geodetic(np.array(p, dtype=float), *ORIGIN)
    return g.mission_item_int_encode(1, 1, seq, frame, cmd, 0, 1, 0, 0, 0, 0,
                                     int(round(lat * 1e7)), int(round(lon * 1e7)), p[2], 0)


def _upload(r: _Rig, points=POINTS):
    out = r.feed(r.g.mission_count_encode(1, 1, len(points), 0))
    for i, p in enumerate(points):
        req = [m for m in out if m.get_type() == "MISSION_REQUEST_INT"]
        assert req and req[0].seq == i and req[0].target_system == 255 and req[0].target_component == 190
        out = r.feed(_item(r.g, i, p, mavlink.MAV_FRAME_GLOBAL if i == 0 else mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT))
    return out


def test_upload_download_roundtrip():
    r = _Rig()
    out = _upload(r)
    ack = [m for m in out if m.get_type() == "MISSION_ACK"]
    assert ack and ack[0].type == mavlink.MAV_MISSION_ACCEPTED
    out = r.feed(r.g.mission_request_list_encode(1, 1, 0))
    assert [m.count for m in out if m.get_type() == "MISSION_COUNT"] == [len(POINTS)]
    for i, p in enumerate(POINTS):
        it = [m for m in r.feed(r.g.mission_request_int_encode(1, 1, i, 0)) if m.get_type() == "MISSION_ITEM_INT"][0]
        lat, lon, _ = frames.enu_to_geodetic(np.array(p, dtype=float), *ORIGIN)
        assert it.seq == i and it.x == int(round(lat * 1e7)) and it.y == int(round(lon * 1e7)) and it.z == p[2]
    # out of range request -> INVALID_SEQUENCE; fence download -> count 0
    out = r.feed(r.g.mission_request_int_encode(1, 1, 99, 0))
    assert out[-1].type == mavlink.MAV_MISSION_INVALID_SEQUENCE
    out = r.feed(r.g.mission_request_list_encode(1, 1, mavlink.MAV_MISSION_TYPE_FENCE))
    assert out[-1].count == 0


def test_upload_refuses_bad_item_and_keeps_old_mission():
    r = _Rig()
    _upload(r)
    out = r.feed(r.g.mission_count_encode(1, 1, 2, 0))
    out = r.feed(_item(r.g, 0, (0, 0, 0)))
    bad = r.g.mission_item_int_encode(1, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 16, 0, 1, 0, 0, 0, 0, 0, 0, 50, 0)
    out = r.feed(bad)
    assert out[-1].get_type() == "MISSION_ACK" and out[-1].type == mavlink.MAV_MISSION_UNSUPPORTED_FRAME
    assert len(r.ap.mission.items) == len(POINTS) and r.ap.counters["mis_rej"] == 1


def test_stalled_upload_is_rerequested_then_cancelled():
    r = _Rig()
    r.feed(r.g.mission_count_encode(1, 1, 3, 0))
    out = r.fly(10.0)
    reqs = [m for m in out if m.get_type() == "MISSION_REQUEST_INT"]
    acks = [m for m in out if m.get_type() == "MISSION_ACK"]
    assert len(reqs) == 5 and all(m.seq == 0 for m in reqs)
    assert len(acks) == 1 and acks[0].type == mavlink.MAV_MISSION_OPERATION_CANCELLED
    assert r.ap.mission.upload is None and r.ap.mission.items == []


def test_auto_flies_each_waypoint_then_rtl():
    r = _Rig()
    _upload(r)
    r.fly(0.1)
    out = r.feed(r.g.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, MODE_AUTO, 0, 0, 0, 0, 0))
    assert out[-1].result == mavlink.MAV_RESULT_ACCEPTED and r.ap.mode == MODE_AUTO
    closest: dict[int, float] = {}

    def each(st):
        leg = r.ap.auto.leg
        if leg is not None:
            d = math.dist(st.position_enu_m[:2], leg.to_enu_m[:2])
            closest[leg.seq] = min(closest.get(leg.seq, 1e9), d)

    out = []
    for _ in range(40):  # at most 200 s; the mission takes about 105 s
        out += r.fly(5.0, each)
        if r.ap.mode != MODE_AUTO:
            break
    reached = [m.seq for m in out if m.get_type() == "MISSION_ITEM_REACHED"]
    assert reached == [1, 2, 3, 4]
    wp_radius = r.ap.params.get("WP_RADIUS")
    assert all(d <= wp_radius + 2.0 for d in closest.values()), closest  # 2 m: one 50 Hz step at 25 m/s
    assert r.ap.mode == MODE_RTL and r.ap.mode_log[-1][2] == "mission end"


def test_auto_refused_without_mission():
    r = _Rig()
    out = r.feed(r.g.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, MODE_AUTO, 0, 0, 0, 0, 0))
    assert out[-1].result == mavlink.MAV_RESULT_FAILED and r.ap.mode == MODE_FBWA


def test_reposition_changes_mode_and_is_flown():
    r = _Rig()
    target = (600.0, -500.0, 150.0)
    lat, lon, _ = frames.enu_to_geodetic(np.array(target), *ORIGIN)
    out = r.feed(r.g.command_int_encode(1, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_CMD_DO_REPOSITION,
                                        0, 0, -1, mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0, 0,
                                        int(round(lat * 1e7)), int(round(lon * 1e7)), target[2]))
    acks = [m for m in out if m.get_type() == "COMMAND_ACK"]
    assert acks[-1].result == mavlink.MAV_RESULT_ACCEPTED and r.ap.mode == MODE_GUIDED
    r.fly(90.0)
    p = r.fl.state().position_enu_m
    radius = r.ap.params.get("WP_LOITER_RAD")
    # loitering about the point: within the loiter radius + 20 m, altitude within 10 m
    assert math.dist(p[:2], target[:2]) <= radius + 20.0 and abs(p[2] - target[2]) < 10.0


def test_reposition_without_change_mode_flag_is_denied_outside_guided():
    r = _Rig()
    out = r.feed(r.g.command_int_encode(1, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_CMD_DO_REPOSITION,
                                        0, 0, -1, 0, 0, 0, 473977420, 85455940, 100))
    assert out[-1].result == mavlink.MAV_RESULT_DENIED and r.ap.mode == MODE_FBWA


def test_guided_mission_item_and_position_target():
    r = _Rig()
    r.feed(r.g.set_mode_encode(1, 1, MODE_GUIDED))
    g = r.g
    lat, lon, _ = frames.enu_to_geodetic(np.array([300.0, 200.0, 0.0]), *ORIGIN)
    it = g.mission_item_int_encode(1, 1, 0, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 16, 2, 0, 0, 0, 0, 0,
                                   int(round(lat * 1e7)), int(round(lon * 1e7)), 120.0, 0)
    out = r.feed(it)
    assert out[-1].get_type() == "MISSION_ACK" and out[-1].type == mavlink.MAV_MISSION_ACCEPTED
    assert r.ap.guided_target_enu == pytest.approx((300.0, 200.0, 120.0), abs=0.05)
    assert r.ap.nav_target(r.fl.state()).kind == "loiter"
    sp = g.set_position_target_global_int_encode(0, 1, 1, mavlink.MAV_FRAME_GLOBAL_INT, 0b110111111000,
                                                 int(round(lat * 1e7)), int(round(lon * 1e7)), 80.0,
                                                 0, 0, 0, 0, 0, 0, 0, 0)
    r.feed(sp)
    assert r.ap.guided_target_enu == pytest.approx((300.0, 200.0, 80.0), abs=0.05)  # AMSL frame, origin alt 0


def test_disarm_in_flight_needs_force():
    r = _Rig()
    out = r.feed(r.g.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0))
    assert out[-1].result == mavlink.MAV_RESULT_FAILED and r.ap.armed and r.ap.counters["arm_rej"] == 1
    out = r.feed(r.g.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0))
    assert out[-1].result == mavlink.MAV_RESULT_ACCEPTED and not r.ap.armed
    assert not r.ap._heartbeat(None, 0).base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    # on the ground (no airspeed): a plain disarm is accepted
    ap = AutopilotSurface(SurfaceConfig(sysid=1, armed=True))
    ap.tick(0, VehicleState(np.array([0.0, 0.0, 0.0]), np.zeros(3), 0.0, 0.0, 0.0))
    out = ap.handle_datagram(bytes(_gcs().command_long_encode(1, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0).pack(_gcs())), 0)
    assert out[-1].result == mavlink.MAV_RESULT_ACCEPTED and not ap.armed


def test_heartbeat_from_autopilot_component():
    r = _Rig()
    hb = r.ap._heartbeat(None, 0)
    assert r.ap.mav.srcComponent == mavlink.MAV_COMP_ID_AUTOPILOT1
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED


def test_ekf_origin_shifts_local_position_only():
    ekf = frames.enu_to_geodetic(np.array([300.0, -400.0, 10.0]), *ORIGIN)  # 500 m away, 10 m higher
    a = AutopilotSurface(SurfaceConfig(sysid=1, ekf_origin=ekf))
    b = AutopilotSurface(SurfaceConfig(sysid=1))
    st = VehicleState(np.array([1000.0, 2000.0, 100.0]), np.array([1.0, 2.0, 3.0]), 0.0, 0.0, 0.0)
    la, lb = a._local_position(st, 0), b._local_position(st, 0)
    # NED relative to the EKF origin: the mission ENU point minus the origin offset (flat earth: < 0.1 m)
    assert la.x == pytest.approx(2000.0 + 400.0, abs=0.1) and la.y == pytest.approx(1000.0 - 300.0, abs=0.1)
    assert la.z == pytest.approx(-(100.0 - 10.0), abs=1e-3)
    assert (la.vx, la.vy, la.vz) == (lb.vx, lb.vy, lb.vz)
    assert a._global_position(st, 0).lat == b._global_position(st, 0).lat
    o = a._gps_global_origin(st, 0)
    assert (o.latitude, o.longitude) == (int(round(ekf[0] * 1e7)), int(round(ekf[1] * 1e7)))
    assert o.altitude == int(round(ekf[2] * 1000))
    assert b._gps_global_origin(st, 0).latitude == int(round(ORIGIN[0] * 1e7))
    h = a._home_position(st, 0)  # home (= mission origin) in the EKF frame
    assert h.x == pytest.approx(400.0, abs=0.1) and h.y == pytest.approx(-300.0, abs=0.1)


def test_global_stream_set_present_by_default():
    r = _Rig()
    out = r.fly(2.1)
    types = {m.get_type() for m in out}
    for t in ("GLOBAL_POSITION_INT", "GPS_RAW_INT", "GPS_GLOBAL_ORIGIN", "HOME_POSITION", "SYS_STATUS", "VFR_HUD",
              "MISSION_CURRENT", "HEARTBEAT"):
        assert t in types, t
    gps = [m for m in out if m.get_type() == "GPS_RAW_INT"][0]
    assert gps.fix_type == mavlink.GPS_FIX_TYPE_3D_FIX


def test_check_item_and_reached_rule():
    ok = MissionItem(1, 3, 16, 1, 0, 0, 0, 0, 47.0, 8.0, 100.0)
    assert check_item(ok) == mavlink.MAV_MISSION_ACCEPTED
    assert check_item(MissionItem(1, 3, 16, 1, 0, 0, 0, 0, 95.0, 8.0, 100.0)) == mavlink.MAV_MISSION_INVALID_PARAM5_X
    assert check_item(MissionItem(1, 3, 16, 1, 0, 0, 0, 0, 47.0, 8.0, math.nan)) == mavlink.MAV_MISSION_INVALID_PARAM7
    assert waypoint_reached((95.0, 0.0), (0.0, 0.0), (100.0, 50.0), 60.0)
    assert not waypoint_reached((0.0, 0.0), (-100.0, 0.0), (100.0, 0.0), 60.0)
    assert waypoint_reached((101.0, 500.0), (0.0, 0.0), (100.0, 0.0), 60.0)  # past the finish line


def test_l1_turns_towards_the_track():
    # flying north, 100 m east of a northbound track at x = 0: turn left (negative roll)
    assert l1_roll_target((100.0, 0.0, 0.0), (0.0, 25.0, 0.0), (0.0, -1000.0), (0.0, 1000.0)) < -0.1
    assert l1_roll_target((-100.0, 0.0, 0.0), (0.0, 25.0, 0.0), (0.0, -1000.0), (0.0, 1000.0)) > 0.1
    assert l1_roll_target((0.0, 0.0, 0.0), (0.0, 25.0, 0.0), (0.0, -1000.0), (0.0, 1000.0)) == pytest.approx(0.0)
    # reference point: L1 ahead on the track, the projection when far off, the end point past it
    assert l1_reference_point((0.0, 0.0), (0.0, -1000.0), (0.0, 1000.0), 100.0) == pytest.approx((0.0, 100.0))
    assert l1_reference_point((500.0, 0.0), (0.0, -1000.0), (0.0, 1000.0), 100.0) == pytest.approx((0.0, 0.0))
    assert l1_reference_point((0.0, 950.0), (0.0, -1000.0), (0.0, 1000.0), 100.0) == (0.0, 1000.0)


def _run_recorded() -> list[bytes]:
    """One scripted in-process run (two links, mission upload, AUTO): every message sent, packed."""
    r = _Rig()
    other = mavlink.MAVLink(None, srcSystem=250, srcComponent=190)
    r.ap.handle_datagram(bytes(other.request_data_stream_encode(1, 1, 10, 4, 1).pack(other)), 0, link=("b", 2))
    _upload(r)
    r.fly(0.1)
    r.feed(r.g.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, MODE_AUTO, 0, 0, 0, 0, 0))
    out: list[bytes] = []
    for _ in range(12 * RATE_HZ):
        r.k += 1
        st = r.fl.state()
        common, per = r.ap.tick_links(r.now_us, st)
        for m in common + [m for link in sorted(per, key=str) for m in per[link]]:
            out.append(bytes(m.pack(r.ap.mav)))
        r.fl.step(r.ap.nav_target(st))
    return out


def test_same_inputs_same_telemetry():
    a, b = _run_recorded(), _run_recorded()
    assert len(a) > 1000 and a == b


def test_origin_options_parse_and_bad_ones_exit_2(capsys):
    from sitl.autopilot import main, parse_geodetic

    assert parse_geodetic(["47.1,8.2,400"], "--origin") == (47.1, 8.2, 400.0)
    assert parse_geodetic(["47.1", "8.2", "400"], "--origin") == (47.1, 8.2, 400.0)
    for bad in (["47.1,8.2"], ["91,8,0"], ["a,b,c"], ["nan,8,0"]):
        with pytest.raises(ValueError, match="--origin"):
            parse_geodetic(bad, "--origin")
    assert main(["--ekf-origin", "47.1,200,0", "--model", "kinematic"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["error: --ekf-origin: out of range: 47.1, 200.0, 0.0"]


def test_new_mission_or_clear_while_in_auto():
    r = _Rig()
    _upload(r)
    r.fly(0.1)
    r.feed(r.g.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, MODE_AUTO, 0, 0, 0, 0, 0))
    r.fly(5.0)
    assert r.ap.auto.leg.seq == 1
    # a new two-waypoint mission: AUTO flies its item 1 at once
    _upload(r, [POINTS[0], (-800.0, 800.0, 150.0)])
    leg = r.ap.auto.leg
    assert leg.seq == 1 and leg.to_enu_m == pytest.approx((-800.0, 800.0, 150.0), abs=0.05)
    # cleared: loiter where the aircraft is
    here = r.fl.state().position_enu_m.copy()
    r.feed(r.g.mission_clear_all_encode(1, 1, 0))
    assert r.ap.auto.leg is None and r.ap.mode == MODE_AUTO
    t = r.ap.nav_target(r.fl.state())
    assert t.kind == "loiter" and math.dist(t.center_enu_m, here[:2]) < 1.0


def test_items_outside_an_upload_are_dropped_and_counted():
    r = _Rig()
    before = r.ap.counters["unhandled"]
    assert r.feed(_item(r.g, 3, POINTS[1])) == []
    assert r.ap.counters["unhandled"] == before + 1 and r.ap.mission.items == []
