"""A pymavlink client flying a live SITL process (real JSBSim, real UDP, lockstep) in GUIDED.

Setpoints are SET_ATTITUDE_TARGET as ArduPlane GUIDED takes them; acceleration
commands go through companion/setpoint.py (eq. 7-9) like the companion's.
All time is simulated time (lockstep), so the figures do not depend on load.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.setpoint import AccelSetpointTracker
from sitl.client import SitlClient, SitlProcess, accel_controller, connect_lockstep, horizontal_axes

pytestmark = pytest.mark.sitl

#: Control period of the scripted companion: 6 physics steps = 50 ms (20 Hz).
CHUNK = 6
RATE_HZ = 120.0
FAST_STREAMS = ["--param", "SR_LOCAL_POS=50", "--param", "SR_ATTITUDE=50"]


@pytest.fixture
def guided():
    """(process, client) in GUIDED, armed, trimmed level flight at 25 m/s, 100 m."""
    proc = SitlProcess(extra_args=["--armed", "--seed", "1"] + FAST_STREAMS).start()
    client = None
    try:
        client = connect_lockstep(proc)
        assert client.set_mode("GUIDED").result == 0
        client.step(CHUNK)
        yield proc, client
    finally:
        if client is not None:
            client.close()
        proc.stop()
        proc.cleanup()


def test_bank_step_30deg_settles_within_3s(guided):
    _, c = guided
    trim = c.last["ATTITUDE"].pitch
    c.run_for(2.0, CHUNK, each=lambda c: c.attitude_target(0.0, trim, 0.45))
    t0 = c.sim_time_s
    target = math.radians(30.0)
    c.run_for(6.0, CHUNK, each=lambda c: c.attitude_target(target, trim + math.radians(2), 0.5))
    att = np.array([a for a in c.tel.attitude if a[0] >= t0])
    t, roll = att[:, 0] - t0, att[:, 1]
    band = 0.05 * target  # 5 % settling band (1.5 deg)
    outside = np.nonzero(np.abs(roll - target) > band)[0]
    t_settle = t[outside[-1] + 1] if len(outside) else 0.0
    assert t[-1] > 5.5
    assert t_settle <= 3.0, f"30 deg bank settled after {t_settle:.2f} s (5 % band)"
    assert np.max(roll) < target + math.radians(5), "overshoot beyond 5 deg"


def test_level_flight_holds_altitude_within_5m_for_60s(guided):
    _, c = guided
    h0 = c.position_enu()[2]

    def a_fn(c, v):  # the companion's altitude hold: PD on altitude -> vertical acceleration
        return np.array([0.0, 0.0, 0.09 * (h0 - c.position_enu()[2]) - 0.45 * v[2]])

    t0 = c.sim_time_s
    c.run_for(60.0, CHUNK, each=accel_controller(a_fn))
    pos = np.array([p for p in c.tel.position if p[0] >= t0])
    alt = -pos[:, 3]
    assert pos[-1, 0] - pos[0, 0] >= 59.9
    assert np.max(np.abs(alt - h0)) < 5.0, f"altitude deviation {np.max(np.abs(alt - h0)):.2f} m"
    assert c.mode_name() == "GUIDED"


def _measured_accel(tel_pos, t_mid, half=0.2):
    """ENU acceleration from LOCAL_POSITION_NED velocities, central difference over +-half s."""
    p = np.array(tel_pos)
    t = p[:, 0]
    v_enu = np.c_[p[:, 5], p[:, 4], -p[:, 6]]
    i1, i2 = np.searchsorted(t, t_mid - half), np.searchsorted(t, t_mid + half)
    return (v_enu[i2] - v_enu[i1]) / (t[i2] - t[i1]), v_enu[(i1 + i2) // 2]


@pytest.mark.parametrize("axis,magnitude", [("horizontal", 3.0), ("vertical", 1.0)])
def test_commanded_acceleration_achieved_within_20pct_after_2s(guided, axis, magnitude):
    _, c = guided

    def a_fn(c, v):
        left, _ = horizontal_axes(v)
        return magnitude * left if axis == "horizontal" else np.array([0.0, 0.0, magnitude])

    tracker = AccelSetpointTracker()
    c.run_for(1.0, CHUNK, each=accel_controller(lambda c, v: np.zeros(3), tracker))
    t0 = c.sim_time_s
    c.run_for(2.5, CHUNK, each=accel_controller(a_fn, tracker))
    a, v = _measured_accel(c.tel.position, t0 + 2.0)
    left, _ = horizontal_axes(v)
    achieved = float(a @ left) if axis == "horizontal" else float(a[2])
    assert abs(achieved - magnitude) <= 0.2 * magnitude, \
        f"{axis} acceleration after 2 s: {achieved:.2f} m/s^2 for {magnitude} commanded"


def test_setpoint_loss_falls_back_to_loiter_within_0p1s(guided):
    _, c = guided
    trim = c.last["ATTITUDE"].pitch
    c.run_for(2.0, CHUNK, each=lambda c: c.attitude_target(math.radians(10), trim, 0.45))
    c.attitude_target(0.0, trim, 0.45)
    t_last = c.sim_time_s  # the autopilot applies it at this grant boundary
    c.step(int(2.8 * RATE_HZ))
    assert c.mode_name() == "GUIDED"
    t_fallback = None
    for _ in range(int(0.6 * RATE_HZ)):  # one physics step at a time around the timeout
        c.step(1)
        if any("timeout" in txt for _, txt in c.tel.statustext):
            t_fallback = c.sim_time_s
            break
    assert t_fallback is not None, c.tel.statustext
    assert abs(t_fallback - (t_last + 3.0)) <= 0.1, f"fallback at {t_fallback - t_last:.3f} s after the last setpoint"
    centre = np.array(c.position_enu())
    c.step(int(1.5 * RATE_HZ))
    assert c.mode_name() == "LOITER"
    assert c.last["HEARTBEAT"].custom_mode == 12
    # loiters about the position where the setpoints stopped: stays near it and near its altitude
    t1 = c.sim_time_s
    c.run_for(60.0, 12)
    pos = np.array([p for p in c.tel.position if p[0] >= t1])
    enu = np.c_[pos[:, 2], pos[:, 1], -pos[:, 3]]
    dist = np.hypot(enu[:, 0] - centre[0], enu[:, 1] - centre[1])
    assert np.max(dist) < 3.0 * 80.0, f"wandered {np.max(dist):.0f} m from the loiter point"
    assert np.max(np.abs(enu[:, 2] - centre[2])) < 15.0


def _scripted_run(seed: int, bank_deg: float) -> tuple[np.ndarray, np.ndarray]:
    proc = SitlProcess(extra_args=["--armed", "--seed", str(seed)] + FAST_STREAMS).start()
    try:
        c = connect_lockstep(proc)
        c.set_mode("GUIDED")
        for k in range(200):  # 10 s of a fixed input script
            roll = math.radians(bank_deg) * math.sin(2 * math.pi * k / 80.0)
            c.attitude_target(roll, math.radians(3.0), 0.5)
            c.step(CHUNK)
        c.close()
        return np.array(c.tel.attitude), np.array(c.tel.position)
    finally:
        proc.stop()
        proc.cleanup()


def test_same_seed_and_inputs_same_trajectory():
    att1, pos1 = _scripted_run(7, 25.0)
    att2, pos2 = _scripted_run(7, 25.0)
    assert len(pos1) > 400 and att1.shape == att2.shape and pos1.shape == pos2.shape
    np.testing.assert_array_equal(att1, att2)
    np.testing.assert_array_equal(pos1, pos2)
    att3, pos3 = _scripted_run(7, 20.0)  # other inputs -> another trajectory (the test can fail)
    assert np.max(np.abs(pos3[-1, 1:4] - pos1[-1, 1:4])) > 1.0
