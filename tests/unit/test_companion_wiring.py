"""Issue 12 wiring, the pure parts: profile resolution, the STATE authority byte, released UAVs as
obstacle tracks, the scenario origin, the launcher's EKF origins / GCS addresses, the authority
timeline of the summary."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from companion.companion_proc import RELEASED_TRACK_BASE, build_parser, released_tracks
from companion.companion_setup import nav_fix, resolve_profile, stream_rates_hz
from companion.geodetic import GeodeticOrigin, geodetic_to_enu
from companion.mesh import codec
from companion.scenario import MISSION_ORIGIN, load_scenario, scenario_from_dict
from sitl.mission.authority_record import authority_timeline
from sitl.mission.launcher import ekf_origins, gcs_address

BASE = ["--uav-id", "1", "--mavlink", "udpout:127.0.0.1:5760"]


def _args(*extra):
    return resolve_profile(build_parser().parse_args(BASE + list(extra)))


def test_hardware_is_the_default_without_clock_and_sitl_with_it():
    a = _args()
    assert (a.profile, a.clock, a.engage) == ("hardware", "realtime", "command")
    b = _args("--clock", "lockstep")
    assert (b.profile, b.clock, b.engage) == ("sitl", "lockstep", "mission-start")
    with pytest.raises(ValueError, match="^--clock: "):
        _args("--profile", "hardware", "--clock", "lockstep")
    with pytest.raises(ValueError, match="^--rc-channel: "):
        _args("--engage", "rc")
    assert "RC_CHANNELS" in stream_rates_hz("hardware") and "RC_CHANNELS" not in stream_rates_hz("sitl")
    assert "RC_CHANNELS" in stream_rates_hz("sitl", "rc")


@pytest.mark.parametrize("state", codec.AUTHORITY_CODES)
def test_state_carries_the_authority(state):
    m = codec.StateMsg(3, 7, 3.5, np.ones(3), np.zeros(3), authority=state)
    back = codec.decode(codec.encode(m))
    assert back.authority == state and back.in_formation == (state != "released")
    with pytest.raises(codec.CodecError, match="state.authority"):     # the sender refuses it (issue 11.3)
        codec.encode(codec.StateMsg(3, 7, 3.5, np.ones(3), np.zeros(3), authority="flying"))


def test_released_uavs_become_obstacle_tracks_from_their_telemetry():
    st = {u: codec.StateMsg(u, 0, 1.0, np.array([10.0 * u, 0, 100]), np.array([20.0, 0, 0]),
                            authority="released" if u == 2 else "engaged") for u in (1, 2, 3)}
    tr = released_tracks(1.0, st, formation_ids=[1, 3])
    assert [t.index for t in tr] == [RELEASED_TRACK_BASE + 2]
    assert np.allclose(tr[0].estimate.position_enu_m, [20.0, 0, 100]) and tr[0].estimate.method == "telemetry"
    assert released_tracks(1.0, st, formation_ids=[1, 2, 3]) == ()      # still in the VFTs: not twice


def test_scenario_origin_default_and_table():
    assert load_scenario("fixedwing").origin == MISSION_ORIGIN
    d = dict(__import__("tomllib").loads((__import__("pathlib").Path(__import__("companion").__file__).parent
                                          / "scenarios" / "fixedwing.toml").read_text()))
    d["origin"] = {"lat_deg": 45.0, "lon_deg": 7.0, "alt_m": 300.0}
    assert scenario_from_dict(d).origin == GeodeticOrigin(45.0, 7.0, 300.0)
    d["origin"] = {"lat_deg": 95.0, "lon_deg": 7.0}
    with pytest.raises(ValueError, match="origin.lat_deg"):
        scenario_from_dict(d)


def test_ekf_origins_are_deterministic_and_within_the_spread():
    scn = load_scenario("fixedwing")
    a, b = ekf_origins(scn, 250.0), ekf_origins(scn, 250.0)
    assert a == b and len(a) == len(scn.uavs)
    enu = np.array([geodetic_to_enu(*o, scn.origin) for o in a])
    assert np.all(np.linalg.norm(enu[:, :2], axis=1) <= 250.0 + 1e-6) and np.ptp(enu[:, 0]) > 50.0
    assert all(np.allclose(geodetic_to_enu(*o, scn.origin), 0.0, atol=1e-6) for o in ekf_origins(scn, 0.0))
    assert gcs_address("udpout:127.0.0.1:14550", 2) == "127.0.0.1:14570"
    with pytest.raises(ValueError, match="^--gcs: "):
        gcs_address("tcp:127.0.0.1:14550", 0)


def test_nav_fix_prefers_local_ned_only_at_the_mission_origin():
    o = MISSION_ORIGIN
    lp = argparse.Namespace(x=1.0, y=2.0, z=-100.0, vx=3.0, vy=4.0, vz=0.0, time_boot_ms=1500)
    # GLOBAL_POSITION_INT of the point 2 m east, 1 m north, 100 m up of the mission origin
    from companion.geodetic import enu_to_geodetic
    lat, lon, alt = enu_to_geodetic(np.array([2.0, 1.0, 100.0]), o)
    g = argparse.Namespace(lat=int(round(float(lat) * 1e7)), lon=int(round(float(lon) * 1e7)),
                           alt=int(round(float(alt) * 1e3)), relative_alt=100_000, vx=300, vy=400, vz=0,
                           time_boot_ms=1500)
    last = {"LOCAL_POSITION_NED": lp, "GLOBAL_POSITION_INT": g}
    pos, vel, boot, src = nav_fix(last, o, o)
    assert src == "LOCAL_POSITION_NED" and np.allclose(pos, [2.0, 1.0, 100.0]) and boot == 1.5
    pos, vel, boot, src = nav_fix(last, o, GeodeticOrigin(o.lat_deg + 0.003, o.lon_deg, 0.0))
    assert src == "GLOBAL_POSITION_INT"
    assert np.allclose(pos, [2.0, 1.0, 100.0], atol=0.02)          # 1e-7 deg = 1.1 cm quantization
    assert np.allclose(vel, [4.0, 3.0, 0.0], atol=1e-5)          # axes rotated by the 2 m offset


def test_authority_timeline_segments_and_refusals():
    ev = [{"kind": "authority", "uav_id": 1, "time_s": 0.5, "from": "standby", "to": "engaged", "cause": "a"},
          {"kind": "authority", "uav_id": 1, "time_s": 4.0, "from": "engaged", "to": "released", "cause": "RTL"},
          {"kind": "engage-refused", "uav_id": 1, "time_s": 6.0, "source": "command", "reason": "autopilot not armed"}]
    tl = authority_timeline(ev, [1, 2], 10.0)
    assert [(s["state"], s["from_s"], s["to_s"]) for s in tl["1"]["segments"]] == \
        [("standby", 0.0, 0.5), ("engaged", 0.5, 4.0), ("released", 4.0, 10.0)]
    assert tl["1"]["final"] == "released" and tl["1"]["refusals"][0]["reason"] == "autopilot not armed"
    assert tl["2"]["final"] == "standby" and tl["2"]["transitions"] == 0
