"""companion.authority: every transition and every refusal of the companion's authority machine
(pure, no I/O; times in s, altitudes m, airspeeds m/s)."""

from __future__ import annotations

import pytest

from companion.authority import (Authority, AuthorityConfig, AuthorityObservation, AuthorityState, EngageSource,
                                 RcSwitch)
from companion.dialect import ardupilot, px4

S = AuthorityState
CMD = (EngageSource.COMMAND,)


def obs(t, mode="GUIDED", armed=True, alt=80.0, aspd=22.0, **kw):
    return AuthorityObservation(time_s=t, mode=mode, armed=armed, alt_agl_m=alt, airspeed_mps=aspd, **kw)


def engaged(cfg=None, dialect=None, mode="GUIDED"):
    a = Authority(cfg or AuthorityConfig.sitl(), dialect or ardupilot())
    out = a.step(obs(0.0, mode=mode, engage=CMD))
    assert out.state == S.ENGAGED
    if mode != a.dialect.companion_mode:
        assert a.step(obs(0.5, mode=a.dialect.companion_mode)).may_command
    return a


# ----------------------------------------------------------------------------- engage
def test_standby_never_commands_nor_requests_a_mode():
    a = Authority()
    for k, mode in enumerate(["FBWA", "GUIDED", "LOITER", "GUIDED"]):
        out = a.step(obs(0.5 * k, mode=mode))
        assert out.state == S.STANDBY and not out.may_command and out.request_mode is None and not out.prestream


def test_engage_by_command_from_fbwa_requests_guided_then_commands_once_there():
    a = Authority()
    out = a.step(obs(0.0, mode="FBWA", engage=CMD))
    assert out.state == S.ENGAGED and not out.may_command and out.request_mode == "GUIDED"
    assert [(x.from_state, x.to_state) for x in out.transitions] == [(S.STANDBY, S.ENGAGED)]
    assert "command" in out.transitions[0].cause
    assert a.step(obs(0.5, mode="FBWA")).request_mode is None          # rate limit: 1 s
    assert a.step(obs(1.0, mode="FBWA")).request_mode == "GUIDED"
    out = a.step(obs(1.5, mode="GUIDED"))
    assert out.state == S.ENGAGED and out.may_command and out.request_mode is None


@pytest.mark.parametrize("kw, needle", [
    ({"armed": False}, "not armed"),
    ({"alt": 3.0}, "altitude 3.0 m < 20.0 m"),
    ({"alt": None}, "altitude unknown"),
    ({"aspd": 4.0}, "airspeed 4.0 m/s < 10.0 m/s"),
    ({"aspd": float("nan")}, "airspeed unknown"),
    ({"mode": None}, "no HEARTBEAT"),
    ({"link_lost": True}, "link to the autopilot lost"),
])
def test_engage_refused_with_a_clear_reason(kw, needle):
    a = Authority()
    out = a.step(obs(0.0, engage=CMD, **kw))
    assert out.state == S.STANDBY and not out.may_command and out.request_mode is None
    assert len(out.refusals) == 1 and needle in out.refusals[0].reason
    assert out.refusals[0].reason.startswith("engage refused: ") and out.refusals[0].source == EngageSource.COMMAND
    assert a.refused == list(out.refusals) and a.history == []


def test_engage_refused_on_the_ground_lists_every_reason():
    out = Authority().step(obs(0.0, armed=False, alt=0.2, aspd=0.0, engage=(EngageSource.MISSION_START,)))
    r = out.refusals[0].reason
    assert "not armed" in r and "altitude 0.2 m" in r and "airspeed 0.0 m/s" in r


def test_engage_thresholds_are_configurable_and_inclusive():
    cfg = AuthorityConfig.sitl(min_engage_alt_m=50.0, min_engage_airspeed_mps=15.0)
    assert Authority(cfg).step(obs(0.0, alt=49.9, engage=CMD)).refusals
    assert Authority(cfg).step(obs(0.0, alt=50.0, aspd=15.0, engage=CMD)).state == S.ENGAGED


def test_rc_switch_engages_on_a_rising_edge_only_and_disengages_when_low():
    cfg = AuthorityConfig.sitl(rc_channel=7)
    a = Authority(cfg)
    ch = lambda v: tuple([1500] * 6 + [v] + [1500] * 11)   # noqa: E731
    assert a.step(obs(0.0, rc_channels_us=ch(1900))).state == S.STANDBY     # high at start: no edge
    assert a.step(obs(0.5, rc_channels_us=ch(1000))).state == S.STANDBY
    out = a.step(obs(1.0, rc_channels_us=ch(1900)))
    assert out.state == S.ENGAGED and "rc" in out.transitions[0].cause
    assert a.step(obs(1.5, rc_channels_us=ch(1500))).state == S.ENGAGED     # between thresholds: no change
    out = a.step(obs(2.0, rc_channels_us=ch(1100)))
    assert out.state == S.RELEASED and not out.may_command and "disengage" in out.transitions[0].cause


def test_rc_switch_ignores_missing_and_unused_channels():
    sw = RcSwitch(3, 1800, 1200)
    assert sw.update(None) is None and sw.update((1000, 1000)) is None        # channel 3 absent
    assert sw.update((0, 0, 1000)) is None and sw.update((0, 0, 65535)) is None
    assert sw.update((0, 0, 1900)) == "engage"


def test_mission_start_engages_in_sitl():
    out = Authority().step(obs(0.0, mode="GUIDED", engage=(EngageSource.MISSION_START,)))
    assert out.state == S.ENGAGED and out.may_command


# ----------------------------------------------------------------------------- release
@pytest.mark.parametrize("mode", ["RTL", "MANUAL", "LOITER", "FBWA"])
def test_a_pilot_mode_change_releases_in_the_same_observation_and_is_never_undone(mode):
    a = engaged()
    out = a.step(obs(1.0, mode=mode))
    assert out.state == S.RELEASED and not out.may_command and out.request_mode is None
    assert out.transitions[0].cause == f"mode changed to {mode}, not requested by the companion"
    for k in range(1, 200):                     # 100 s: never re-requested, never commands
        o = a.step(obs(1.0 + 0.5 * k, mode=("GUIDED" if k % 7 == 0 else mode)))
        assert o.state == S.RELEASED and o.request_mode is None and not o.may_command


def test_disarm_releases_in_the_same_observation():
    a = engaged()
    out = a.step(obs(1.0, armed=False))
    assert out.state == S.RELEASED and not out.may_command and out.transitions[0].cause == "disarmed"


def test_disarm_while_suspended_releases():
    a = engaged()
    a.step(obs(1.0, link_lost=True))
    a.step(obs(4.0, link_lost=True))
    assert a.step(obs(4.5, mode="LOITER")).state == S.SUSPENDED
    assert a.step(obs(5.0, mode="LOITER", armed=False)).state == S.RELEASED


def test_disengage_by_command_releases_and_reengage_resumes():
    a = engaged()
    out = a.step(obs(1.0, disengage=CMD))
    assert out.state == S.RELEASED and not out.may_command
    out = a.step(obs(2.0, engage=CMD))
    assert out.state == S.ENGAGED and out.may_command
    assert [x.to_state for x in a.history] == [S.ENGAGED, S.RELEASED, S.ENGAGED]


def test_reengage_after_a_pilot_release_requests_guided_again():
    a = engaged()
    a.step(obs(1.0, mode="FBWA"))
    out = a.step(obs(10.0, mode="FBWA", engage=CMD))
    assert out.state == S.ENGAGED and out.request_mode == "GUIDED" and not out.may_command


def test_engage_timeout_releases_when_the_autopilot_never_enters_guided():
    a = Authority(AuthorityConfig.sitl(engage_timeout_s=5.0))
    a.step(obs(0.0, mode="FBWA", engage=CMD))
    assert a.step(obs(5.0, mode="FBWA")).state == S.ENGAGED
    out = a.step(obs(5.5, mode="FBWA"))
    assert out.state == S.RELEASED and "did not enter GUIDED within 5 s" in out.transitions[0].cause


def test_engaged_but_disarmed_heartbeat_in_guided_does_not_command():
    a = engaged()
    out = a.step(obs(1.0, armed=False))
    assert not out.may_command


# ----------------------------------------------------------------------------- guided timeout
def test_guided_timeout_fallback_after_link_loss_is_retaken():
    a = engaged()
    a.step(obs(1.0, link_lost=True))
    a.step(obs(3.0, link_lost=True))
    out = a.step(obs(4.5, mode="LOITER"))           # link back: its HEARTBEAT shows the fallback
    assert out.state == S.SUSPENDED and not out.may_command and out.request_mode == "GUIDED"
    assert "fell back to LOITER" in out.transitions[0].cause
    out = a.step(obs(5.0, mode="GUIDED"))
    assert out.state == S.ENGAGED and out.may_command and out.transitions[0].cause.startswith("retaken")


def test_no_mode_request_while_the_link_is_still_lost():
    a = engaged()
    a.step(obs(1.0, link_lost=True))
    out = a.step(obs(1.5, mode="LOITER", link_lost=True))
    assert out.state == S.SUSPENDED and out.request_mode is None
    assert a.step(obs(2.0, mode="LOITER")).request_mode == "GUIDED"


def test_fallback_after_starved_setpoints_or_reported_is_retaken():
    a = engaged()
    a.step(obs(1.0, setpoints_starved=True))
    assert a.step(obs(1.5, mode="LOITER")).state == S.SUSPENDED
    b = engaged()
    assert b.step(obs(1.0, mode="LOITER", fallback_reported=True)).state == S.SUSPENDED


def test_fallback_mode_long_after_the_link_came_back_is_a_pilot_change():
    a = engaged(AuthorityConfig.sitl(fallback_grace_s=2.0))
    a.step(obs(1.0, link_lost=True))
    a.step(obs(2.0))
    out = a.step(obs(3.5, mode="LOITER"))            # 2.5 s after the last loss
    assert out.state == S.RELEASED


@pytest.mark.parametrize("n", [1, 3])
def test_guided_timeout_fallback_is_retaken_at_most_n_per_minute(n):
    a = engaged(AuthorityConfig.sitl(max_retakes=n, retake_window_s=60.0))
    t, states = 1.0, []
    for _ in range(n + 1):                          # n + 1 link losses, 10 s apart
        a.step(obs(t, link_lost=True))
        o = a.step(obs(t + 1.0, mode="LOITER"))
        states.append(o.state)
        if o.state == S.SUSPENDED:
            assert a.step(obs(t + 1.5, mode="GUIDED")).state == S.ENGAGED
        t += 10.0
    assert states == [S.SUSPENDED] * n + [S.RELEASED]
    assert "retake limit reached" in a.history[-1].cause


def test_retake_budget_recovers_after_the_window():
    a = engaged(AuthorityConfig.sitl(max_retakes=1, retake_window_s=60.0))
    a.step(obs(1.0, link_lost=True))
    assert a.step(obs(2.0, mode="LOITER")).state == S.SUSPENDED
    a.step(obs(2.5, mode="GUIDED"))
    a.step(obs(62.5, link_lost=True))
    assert a.step(obs(63.0, mode="LOITER")).state == S.SUSPENDED      # the first retake is 61 s old


def test_hardware_profile_never_retakes():
    a = engaged(AuthorityConfig.hardware())
    a.step(obs(1.0, link_lost=True))
    a.step(obs(4.0, link_lost=True))
    out = a.step(obs(4.5, mode="LOITER"))
    assert out.state == S.RELEASED and out.request_mode is None and "retake_after_timeout is off" in \
        out.transitions[0].cause


def test_a_non_fallback_mode_after_link_loss_releases():
    a = engaged()
    a.step(obs(1.0, link_lost=True))
    assert a.step(obs(1.5, mode="RTL")).state == S.RELEASED    # an autopilot failsafe other than the timeout


def test_pilot_change_while_suspended_releases():
    a = engaged()
    a.step(obs(1.0, link_lost=True))
    a.step(obs(1.5, mode="LOITER"))
    out = a.step(obs(2.0, mode="MANUAL"))
    assert out.state == S.RELEASED and "MANUAL" in out.transitions[0].cause


def test_suspended_is_bounded():
    a = engaged(AuthorityConfig.sitl(max_suspended_s=20.0, engage_timeout_s=100.0))
    a.step(obs(1.0, link_lost=True))
    a.step(obs(1.5, mode="LOITER"))
    assert a.step(obs(21.5, mode="LOITER")).state == S.SUSPENDED
    out = a.step(obs(22.0, mode="LOITER"))
    assert out.state == S.RELEASED and "not retaken within 20 s" in out.transitions[0].cause


# ----------------------------------------------------------------------------- the companion's own requests
def test_hold_mode_the_companion_requests_is_not_a_pilot_change():
    a = engaged()
    out = a.step(obs(1.0, hold_mode="LOITER"))
    assert out.request_mode == "LOITER" and not out.may_command
    out = a.step(obs(1.5, mode="LOITER", hold_mode="LOITER"))
    assert out.state == S.ENGAGED and out.request_mode is None and not out.may_command
    out = a.step(obs(2.5, mode="LOITER"))            # hold over: back to GUIDED
    assert out.request_mode == "GUIDED"
    assert a.step(obs(3.0, mode="GUIDED")).may_command


def test_mode_requests_sent_elsewhere_count_as_the_companions():
    a = engaged()
    assert a.step(obs(1.0, mode="RTL", sent_mode_requests=("RTL",))).state == S.ENGAGED
    b = engaged(AuthorityConfig.sitl(own_request_valid_s=5.0))
    b.step(obs(1.0, sent_mode_requests=("RTL",)))
    assert b.step(obs(6.5, mode="RTL")).state == S.RELEASED     # the request is 5.5 s old


def test_time_must_not_go_back():
    a = Authority()
    a.step(obs(1.0))
    with pytest.raises(ValueError, match="time_s"):
        a.step(obs(0.5))


@pytest.mark.parametrize("kw", [{"max_retakes": -1}, {"min_engage_alt_m": float("nan")}, {"rc_channel": 19},
                                {"rc_engage_us": 1200, "rc_release_us": 1200}])
def test_config_rejects_bad_values(kw):
    with pytest.raises(ValueError):
        AuthorityConfig(**kw)


# ----------------------------------------------------------------------------- PX4
def test_px4_prestreams_before_requesting_offboard():
    a = Authority(AuthorityConfig.sitl(), px4(prestream_min_s=1.0))
    out = a.step(obs(0.0, mode="POSCTL", engage=CMD))
    assert out.state == S.ENGAGED and out.prestream and not out.may_command and out.request_mode is None
    assert a.step(obs(0.5, mode="POSCTL")).request_mode is None
    out = a.step(obs(1.0, mode="POSCTL"))
    assert out.prestream and out.request_mode == "OFFBOARD"
    out = a.step(obs(1.5, mode="OFFBOARD"))
    assert out.may_command and not out.prestream


def test_px4_offboard_loss_fallback_is_the_com_obl_rc_act_mode():
    a = engaged(dialect=px4(com_obl_rc_act=5), mode="OFFBOARD")
    a.step(obs(1.0, mode="OFFBOARD", link_lost=True))
    assert a.step(obs(2.5, mode="LOITER")).state == S.SUSPENDED
    b = engaged(dialect=px4(com_obl_rc_act=5), mode="OFFBOARD")
    b.step(obs(1.0, mode="OFFBOARD", link_lost=True))
    assert b.step(obs(2.5, mode="POSCTL")).state == S.RELEASED     # not this autopilot's fallback
