"""companion.dialect: ArduPlane and PX4 mode encoding, the companion's mode, fallbacks, mode requests."""

from __future__ import annotations

import pytest
from pymavlink import mavutil

from companion.dialect import (PX4_OBL_RC_ACT_MODES, ardupilot, dialect, px4, px4_custom_mode, px4_main_sub)


def test_ardupilot_table_is_pymavlinks_and_round_trips():
    d = ardupilot()
    assert d.modes == {v: k for k, v in mavutil.mode_mapping_apm.items()}
    for num, name in mavutil.mode_mapping_apm.items():
        assert d.mode_name(num) == name and d.custom_mode(name) == num
    # the numbers REFERENCE.md lists for ArduPlane
    assert [d.custom_mode(n) for n in ("MANUAL", "CIRCLE", "STABILIZE", "FBWA", "AUTO", "RTL", "LOITER", "TAKEOFF",
                                       "GUIDED")] == [0, 1, 2, 5, 10, 11, 12, 13, 15]
    assert d.companion_mode == "GUIDED" and d.fallback_modes == {"LOITER"} and not d.prestream_required


def test_px4_custom_mode_bits():
    assert px4_custom_mode(6) == 6 << 16 == 0x00060000
    assert px4_custom_mode(4, 5) == (4 << 16) | (5 << 24)
    assert px4_main_sub(px4_custom_mode(4, 5)) == (4, 5)
    with pytest.raises(ValueError):
        px4_custom_mode(256)


def test_px4_modes_agree_with_pymavlinks_decoder():
    d = px4()
    for name, c in d.modes.items():
        assert d.mode_name(c) == name
        assert mavutil.interpret_px4_mode(0, c) == name     # pymavlink's own PX4 decoder
    assert d.custom_mode("OFFBOARD") >> 16 == 6 and d.companion_mode == "OFFBOARD"


def test_px4_non_auto_modes_ignore_sub_mode_bits_and_unknowns_do_not_raise():
    d = px4()
    assert d.mode_name(px4_custom_mode(6, 3)) == "OFFBOARD"
    assert d.mode_name(px4_custom_mode(4, 200)).startswith("UNKNOWN")
    assert ardupilot().mode_name(99) == "UNKNOWN(99)"
    with pytest.raises(ValueError, match="unknown mode"):
        d.custom_mode("GUIDED")


def test_px4_entry_rules_and_fallback_per_com_obl_rc_act():
    d = px4()
    assert d.prestream_required and d.prestream_min_rate_hz == 2.0 and d.setpoint_timeout_s == 1.0
    assert d.setpoint_rate_hz > d.prestream_min_rate_hz
    assert d.fallback_modes == {"POSCTL"}                      # COM_OBL_RC_ACT default 0: Position
    for act, mode in PX4_OBL_RC_ACT_MODES.items():
        assert px4(com_obl_rc_act=act).fallback_modes == ({mode} if mode else set())
    with pytest.raises(ValueError):
        px4(com_obl_rc_act=9)


@pytest.mark.parametrize("name, mode", [("ardupilot", "GUIDED"), ("ardupilot", "RTL"), ("px4", "OFFBOARD"),
                                        ("px4", "RTL"), ("px4", "LOITER")])
def test_mode_request_fields_round_trip(name, mode):
    d = dialect(name)
    r = d.mode_request(mode)
    assert r.command == 176 and r.param1 == 1.0 and r.base_mode == 1
    assert r.custom_mode == d.custom_mode(mode)
    assert d.mode_from_command(r.param1, r.param2, r.param3) == mode
    if name == "ardupilot":
        assert (r.param2, r.param3) == (float(d.custom_mode(mode)), 0.0)
    else:
        assert (r.param2, r.param3) == tuple(float(x) for x in px4_main_sub(r.custom_mode))
    assert d.mode_from_command(0.0, r.param2, r.param3) is None     # custom-mode flag not set


def test_unknown_dialect_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown dialect 'apm'"):
        dialect("apm")


def test_setpoint_rate_problem():
    assert px4().setpoint_rate_problem(10.0) is None and ardupilot().setpoint_rate_problem(2.0) is None
    assert "needs more than 2 Hz" in px4().setpoint_rate_problem(2.0)       # a 0.5 s cycle is not enough for PX4
    assert "falls back after 3 s" in ardupilot().setpoint_rate_problem(0.25)
    assert "falls back after 0.3 s" in px4(com_of_loss_t_s=0.3).setpoint_rate_problem(3.0)
    assert "finite number" in ardupilot().setpoint_rate_problem(float("nan"))
