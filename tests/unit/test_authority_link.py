"""companion.authority_link: the authority machine on a real AutopilotLink (loopback UDP, a scripted
autopilot): a gimbal heartbeat is no observation, a pilot's RTL stops the mode requests for good,
engage by MAV_CMD_USER_1 from a GCS, refusals reach the GCS as STATUSTEXT."""

from __future__ import annotations

import pytest

from companion.authority import Authority, AuthorityConfig, AuthorityState
from companion.authority_link import apply_output, observe_link
from companion.link import AutopilotLink
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from tests.unit.test_link_hygiene import SYSID, Peer, hb


@pytest.fixture()
def peer():
    p = Peer()
    yield p
    p.sock.close()


@pytest.fixture()
def link(peer):
    lk = AutopilotLink(f"udpout:127.0.0.1:{peer.port}", target_system=SYSID, auto_heartbeat=False)
    lk.heartbeat()
    yield lk
    lk.close()


def telemetry(g, rel_alt_m=80.0, aspd=22.0):
    return [g.global_position_int_encode(0, 473977420, 85455940, 568000, int(rel_alt_m * 1000), 0, 0, 0, 0),
            g.vfr_hud_encode(aspd, aspd, 0, 50, 568.0, 0.0)]


def cycle(link, auth, t, **kw):
    link.drain()
    out = auth.step(observe_link(link, t, link_lost=False, **kw))
    return out, apply_output(link, out, uav_id=SYSID)


def do_set_modes(msgs):
    return [m for m in msgs if m.get_type() == "COMMAND_LONG" and m.command == mavlink.MAV_CMD_DO_SET_MODE]


def test_engage_by_gcs_command_then_pilot_rtl_releases_and_no_mode_request_follows(link, peer):
    g, gcs = peer.enc(), peer.enc(255, 190)
    auth = Authority(AuthorityConfig.sitl())
    peer.send(link, hb(g, custom=5), *telemetry(g))                      # FBWA, armed, flying
    out, _ = cycle(link, auth, 0.0)
    assert out.state == AuthorityState.STANDBY and not do_set_modes(peer.recv_all())
    peer.send(link, gcs.command_long_encode(SYSID, 191, mavlink.MAV_CMD_USER_1, 0, 1, 0, 0, 0, 0, 0, 0),
              sysid=255, compid=190)
    out, recs = cycle(link, auth, 0.5)
    assert out.state == AuthorityState.ENGAGED and recs[0]["to"] == "engaged"
    sent = do_set_modes(peer.recv_all())
    assert len(sent) == 1 and sent[0].param2 == 15.0                     # GUIDED
    peer.send(link, hb(g, custom=15))
    out, _ = cycle(link, auth, 1.0)
    assert out.may_command
    # six gimbal heartbeats in MANUAL: no observation, no mode request
    peer.send(link, *[hb(peer.enc(SYSID, 154), mtype=mavlink.MAV_TYPE_GIMBAL, custom=0,
                         ap=mavlink.MAV_AUTOPILOT_INVALID) for _ in range(6)], compid=154)
    out, _ = cycle(link, auth, 1.5)
    assert out.may_command and out.state == AuthorityState.ENGAGED and not do_set_modes(peer.recv_all())
    # the pilot's RTL: released in this cycle, never a DO_SET_MODE afterwards
    peer.send(link, hb(g, custom=11))
    out, recs = cycle(link, auth, 2.0)
    assert out.state == AuthorityState.RELEASED and not out.may_command and "RTL" in recs[0]["cause"]
    for k in range(20):
        peer.send(link, hb(g, custom=11))
        cycle(link, auth, 2.5 + 0.5 * k)
    msgs = peer.recv_all()
    assert not do_set_modes(msgs)
    assert any(m.get_type() == "STATUSTEXT" and "released" in m.text for m in msgs)


def test_engage_refused_on_the_ground_tells_the_gcs(link, peer):
    g, gcs = peer.enc(), peer.enc(255, 190)
    auth = Authority(AuthorityConfig.hardware())
    peer.send(link, hb(g, custom=0, armed=False), *telemetry(g, rel_alt_m=0.1, aspd=0.0))
    peer.send(link, gcs.param_set_encode(SYSID, 191, b"SKW_ENGAGE", 1.0, mavlink.MAV_PARAM_TYPE_INT8),
              sysid=255, compid=190)
    out, recs = cycle(link, auth, 0.0)
    assert out.state == AuthorityState.STANDBY and recs[0]["kind"] == "engage-refused"
    assert "not armed" in recs[0]["reason"] and "altitude 0.1 m" in recs[0]["reason"]
    msgs = peer.recv_all()
    assert not do_set_modes(msgs)
    assert any(m.get_type() == "STATUSTEXT" and m.text.startswith("engage refused") for m in msgs)


def test_rc_channels_reach_the_observation(link, peer):
    g = peer.enc()
    peer.send(link, hb(g), g.rc_channels_encode(0, 8, *([1500] * 6 + [1900, 1000] + [0] * 10), 255))
    link.drain()
    o = observe_link(link, 0.0, link_lost=False, mission_start=True)
    assert o.rc_channels_us[:8] == (1500,) * 6 + (1900, 1000) and len(o.rc_channels_us) == 8
    assert o.engage and o.engage[0].value == "mission-start" and o.mode == "GUIDED" and o.armed
