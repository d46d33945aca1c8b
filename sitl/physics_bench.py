"""Step responses of the JSBSim UAV flown directly by the Skyweave control laws.

Used by ``tests/integration/test_jsbsim_*.py`` and ``scripts/bench_autopilot.py``.
No MAVLink here: the companion-side conversion (:mod:`companion.setpoint`) feeds
the attitude loop (:class:`sitl.control.AttitudeController`) in-process, so these
are the physical/loop figures the MAVLink path can at best reproduce.

Every run is a pure function of its arguments (JSBSim is deterministic).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from companion.envelope import AircraftEnvelope, load_envelope
from companion.setpoint import accel_to_attitude_setpoint
from sitl.control import AttitudeController, AttitudeGains
from sitl.jsbsim_sim import InitialCondition, JsbsimSim

#: Columns of a trace array (``Trace.data[:, COL]``).
T_S, ROLL_RAD, PITCH_RAD, ALT_M, AIRSPEED_MPS, VE, VN, VU, ROLL_TGT_RAD, PITCH_TGT_RAD, THROTTLE = range(11)
N_COLS = 11


@dataclass(frozen=True)
class Trace:
    """A flown trajectory: ``data`` ``[N, N_COLS]`` (see the column constants), plus a label."""

    label: str
    data: np.ndarray


def _row(st, roll_t, pitch_t, thr):
    v = st.velocity_enu_mps
    return (st.time_s, st.roll_rad, st.pitch_rad, st.position_enu_m[2], st.airspeed_mps, v[0], v[1], v[2],
            roll_t, pitch_t, thr)


def _new_sim(airspeed_mps: float, rate_hz: float, alt_m: float = 150.0, track_rad: float = 0.0):
    sim = JsbsimSim(rate_hz=rate_hz)
    st = sim.reset(InitialCondition((0.0, 0.0, alt_m), track_rad, airspeed_mps))
    return sim, st


def bank_step(bank_deg: float = 30.0, airspeed_mps: float = 25.0, t_step_s: float = 1.0,
              duration_s: float = 8.0, rate_hz: float = 120.0,
              gains: AttitudeGains = AttitudeGains()) -> Trace:
    """Roll-target step 0 -> ``bank_deg`` at ``t_step_s``; pitch target = trim pitch, trim throttle."""
    sim, st = _new_sim(airspeed_mps, rate_hz)
    ctl = AttitudeController(gains, sim.dt_s)
    tr = sim.trim
    rows = []
    for _ in range(int(round(duration_s * rate_hz))):
        roll_t = math.radians(bank_deg) if st.time_s >= t_step_s - 1e-9 else 0.0
        cmd = ctl.update(roll_t, tr.pitch_rad, tr.throttle, st)
        sim.set_controls(cmd.aileron, cmd.elevator, cmd.rudder, cmd.throttle)
        st = sim.step()
        rows.append(_row(st, roll_t, tr.pitch_rad, cmd.throttle))
    return Trace(f"bank step {bank_deg:g} deg at {airspeed_mps:g} m/s", np.array(rows))


def settling_time(trace: Trace, target: float, t_step_s: float, tol: float, col: int = ROLL_RAD) -> float:
    """Time after ``t_step_s`` from which ``|x - target| <= tol`` holds to the end (inf if never)."""
    d = trace.data
    after = d[d[:, T_S] >= t_step_s]
    out = np.abs(after[:, col] - target) > tol
    if not np.any(out):
        return 0.0
    last = int(np.nonzero(out)[0][-1])
    if last == len(after) - 1:
        return math.inf
    return float(after[last + 1, T_S] - t_step_s)


def fly_accel_command(accel_fn, duration_s: float, airspeed_mps: float = 25.0, rate_hz: float = 120.0,
                      setpoint_hz: float = 20.0, envelope: AircraftEnvelope | None = None,
                      gains: AttitudeGains = AttitudeGains(), label: str = "accel",
                      alt_m: float = 150.0) -> Trace:
    """Fly ``accel_fn(state, t0_state) -> a_enu [3]`` through companion.setpoint + the attitude loop.

    The setpoint is recomputed at ``setpoint_hz`` (as the companion would send
    SET_ATTITUDE_TARGET) from the current velocity and heading; the attitude
    loop runs at the simulation rate.
    """
    env = envelope if envelope is not None else load_envelope()
    sim, st = _new_sim(airspeed_mps, rate_hz, alt_m)
    st0 = st
    ctl = AttitudeController(gains, sim.dt_s, trim_alpha_fn=env.trim_alpha_at, trim_airspeed_mps=airspeed_mps)
    every = max(1, int(round(rate_hz / setpoint_hz)))
    rows = []
    sp = None
    for k in range(int(round(duration_s * rate_hz))):
        if k % every == 0:
            a = np.asarray(accel_fn(st, st0), dtype=np.float64)
            sp = accel_to_attitude_setpoint(a, st.velocity_enu_mps, st.yaw_rad, env)
        cmd = ctl.update(sp.roll_rad, sp.pitch_rad, sp.thrust, st)
        sim.set_controls(cmd.aileron, cmd.elevator, cmd.rudder, cmd.throttle)
        st = sim.step()
        rows.append(_row(st, sp.roll_rad, sp.pitch_rad, sp.thrust))
    return Trace(label, np.array(rows))


def left_unit(v_enu) -> np.ndarray:
    """Horizontal unit vector 90 deg to the left of the ENU velocity's track."""
    chi = math.atan2(v_enu[1], v_enu[0])
    return np.array([-math.sin(chi), math.cos(chi), 0.0])


def along_unit(v_enu) -> np.ndarray:
    """Horizontal unit vector along the ENU velocity's track."""
    chi = math.atan2(v_enu[1], v_enu[0])
    return np.array([math.cos(chi), math.sin(chi), 0.0])


def accel_command(lateral_mps2: float = 0.0, vertical_mps2: float = 0.0, along_mps2: float = 0.0):
    """An ``accel_fn`` holding a lateral (left +), vertical (up +) and along-track command."""
    def fn(st, _st0):
        v = st.velocity_enu_mps
        return lateral_mps2 * left_unit(v) + along_mps2 * along_unit(v) + np.array([0.0, 0.0, vertical_mps2])
    return fn


def achieved_components(trace: Trace, t_from_s: float, t_to_s: float) -> tuple[float, float, float]:
    """Mean (lateral, vertical, along-track) acceleration over [t_from, t_to], m/s^2.

    Finite differences of the ENU velocity, projected at each step on the
    left / up / along unit vectors of the current track.
    """
    d = trace.data
    vel = d[:, [VE, VN, VU]]
    t = d[:, T_S]
    acc = np.gradient(vel, t, axis=0)
    m = (t >= t_from_s) & (t <= t_to_s)
    lat, up, al = [], [], []
    for a, v in zip(acc[m], vel[m]):
        lat.append(a @ left_unit(v))
        up.append(a[2])
        al.append(a @ along_unit(v))
    return float(np.mean(lat)), float(np.mean(up)), float(np.mean(al))


def altitude_hold_command(kp: float = 0.4, kd: float = 0.9, kv: float = 0.3):
    """Companion-side level-flight law: a_z = kp (h0 - h) - kd v_z, a_along = kv (V0 - V)."""
    def fn(st, st0):
        v = st.velocity_enu_mps
        az = kp * (st0.position_enu_m[2] - st.position_enu_m[2]) - kd * v[2]
        return kv * (st0.airspeed_mps - st.airspeed_mps) * along_unit(v) + np.array([0.0, 0.0, az])
    return fn


def raw_step_rate(n_steps: int = 24000, rate_hz: float = 120.0) -> float:
    """JSBSim steps per wall-clock second for the trimmed UAV, no control, no records."""
    sim, _ = _new_sim(25.0, rate_hz)
    sim.set_controls(throttle=sim.trim.throttle)
    t0 = time.perf_counter()
    sim.step_raw(n_steps)
    return n_steps / (time.perf_counter() - t0)
