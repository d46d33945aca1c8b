"""companion.link hygiene against a live SITL autopilot process (lockstep, kinematic model): the
stream rates asked with SET_MESSAGE_INTERVAL arrive and are measured within 5 %, an impossible
rate is reported, mode / armed come from the autopilot's HEARTBEAT, HOME_POSITION is kept."""

from __future__ import annotations

import logging

import pytest

from sitl.clock import LockstepCoordinator
from sitl.client import SitlProcess

pytestmark = pytest.mark.sitl

STEPS_PER_S = 120           #: the SITL's default physics rate (--rate-hz 120)


def test_streams_requested_measured_and_a_shortfall_warned(caplog):
    from companion.link import AutopilotLink

    proc = SitlProcess(model="kinematic", extra_args=["--armed"]).start()
    link = None
    try:
        link = AutopilotLink(f"udpout:127.0.0.1:{proc.port}", target_system=proc.sysid,
                             lockstep=LockstepCoordinator([("127.0.0.1", proc.lockstep_port)], timeout_s=20.0), timeout_s=20.0, rate_window_s=4.0)
        link.handshake(set_mode=False)
        wanted = {"ATTITUDE": 25.0, "GLOBAL_POSITION_INT": 10.0, "VFR_HUD": 5.0}
        how = link.request_streams(wanted, timeout_s=1.0)
        assert how == {k: "interval" for k in wanted}
        link.request_origins()
        for _ in range(5 * 10):                 # 5 s simulated, 0.1 s grants
            link.grant(STEPS_PER_S // 10)
        rates = link.rx_rates_hz()
        for name, hz in wanted.items():
            assert rates[name] == pytest.approx(hz, rel=0.05), (name, rates[name])
        assert link.verify_streams() == []
        assert link.armed is True and link.autopilot_mode_name in {"MANUAL", "FBWA", "GUIDED", "LOITER", "RTL"}
        assert link.hb_ignored == 0 and link.home is not None
        # 400 Hz is above what a 120 Hz autopilot can send: measured below 80 %, warned
        assert link.request_streams({"ATTITUDE": 400.0}, timeout_s=1.0) == {"ATTITUDE": "interval"}
        for _ in range(5 * 10):
            link.grant(STEPS_PER_S // 10)
        with caplog.at_level(logging.WARNING, logger="companion.link"):
            short = link.verify_streams()
        assert [s.message for s in short] == ["ATTITUDE"] and short[0].measured_hz <= 121.0
        assert "stream rate not met: ATTITUDE" in caplog.text
    finally:
        if link is not None:
            link.close()
        proc.stop()
    proc.cleanup()
