"""Following error of one JSBSim aircraft in turbulence, the companion chain in-process (issue 15:
where the 3 m following-error goal is lost, and which loop a retune would have to change).

No MAVLink, no mesh, no lockstep: one trimmed JSBSim UAV at 100 m in JSBSim's Milspec turbulence
(:func:`sitl.weather.apply_turbulence`, the autopilot's own seeding), its VFT a point moving east at
25 m/s from the aircraft's start. Every ``dt_cmd_s`` (the mission cycle, 0.5 s) the analytic follower
``v_cmd = (u_ie(t + L) - u) / L`` and the companion's :class:`companion.pipeline.actuate.Actuator`
(the velocity loop with time constant ``vel_tau_s``, the setpoint tracker; the true state as its
telemetry) give the SET_ATTITUDE_TARGET; the SITL autopilot's :class:`sitl.control.AttitudeController`
(``gains``) flies it at the physics rate (120 Hz). Figures over ``[t_from_s, duration_s]`` at the
command instants: the mean of ``|u - u_ie|`` (eq. 13) and the RMS of its along-track, cross-track and
vertical components, m. Everything is deterministic in ``seed`` (JSBSim's turbulence generator).

``python -m sitl.gust_probe`` prints the variants of :data:`VARIANTS` over seeds (a heavy command:
JSBSim, about 3 s CPU per 200 s flight).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys

import numpy as np
from scipy import stats

from companion.awpf.fixedwing import VEL_LOOP_TAU_S
from companion.environment import EnvironmentSpec
from companion.envelope import load_envelope
from companion.pipeline.actuate import Actuator
from sitl.control import AttitudeController, AttitudeGains
from sitl.jsbsim_sim import InitialCondition, JsbsimSim
from sitl.weather import apply_turbulence

#: moderate Milspec turbulence, as the weather table and fixedwing_wind
TURBULENCE = EnvironmentSpec(turbulence="milspec", turbulence_severity=4, turbulence_wind_20ft_mps=15.24)


def fly(seed: int, *, duration_s: float = 200.0, t_from_s: float = 30.0, dt_cmd_s: float = 0.5,
        lookahead_s: float = 2.0, vel_tau_s: float = VEL_LOOP_TAU_S, gains: AttitudeGains = AttitudeGains(),
        env: EnvironmentSpec = TURBULENCE, airspeed_mps: float = 25.0, rate_hz: float = 120.0) -> dict:
    """One flight (module docstring): ``{"mean_m", "rms_along_m", "rms_cross_m", "rms_up_m"}``."""
    envl = load_envelope()
    sim = JsbsimSim(rate_hz=rate_hz)
    st = sim.reset(InitialCondition((0.0, 0.0, 100.0), 0.0, airspeed_mps))
    apply_turbulence(sim, env, seed)
    ctl = AttitudeController(gains, sim.dt_s, trim_alpha_fn=envl.trim_alpha_at, trim_airspeed_mps=airspeed_mps,
                             trim_throttle=sim.trim.throttle)
    act = Actuator(vel_tau_s)
    p0 = np.array(st.position_enu_m, dtype=np.float64)
    v_l = np.array([airspeed_mps, 0.0, 0.0])
    every = max(1, int(round(dt_cmd_s * rate_hz)))
    errs = []
    sp = None
    for k in range(int(round(duration_s * rate_hz))):
        if k % every == 0:
            t = st.time_s
            u = np.asarray(st.position_enu_m, dtype=np.float64)
            v_cmd = (p0 + v_l * (t + lookahead_s) - u) / lookahead_s
            _, sp = act.update(t, u, st.velocity_enu_mps, st.yaw_rad, v_cmd, st.airspeed_mps)
            if t >= t_from_s:
                errs.append(u - (p0 + v_l * t))
        cmd = ctl.update(sp.roll_rad, sp.pitch_rad, sp.thrust, st)
        sim.set_controls(cmd.aileron, cmd.elevator, cmd.rudder, cmd.throttle)
        st = sim.step()
    e = np.array(errs)
    return {"mean_m": float(np.linalg.norm(e, axis=1).mean()), "rms_along_m": float(np.sqrt(np.mean(e[:, 0] ** 2))),
            "rms_cross_m": float(np.sqrt(np.mean(e[:, 1] ** 2))), "rms_up_m": float(np.sqrt(np.mean(e[:, 2] ** 2)))}


_G = AttitudeGains()
#: name -> keyword arguments of :func:`fly`
VARIANTS: dict[str, dict] = {
    "shipped (tau 1 s, L 2 s, 2 Hz)": {},
    "autopilot pitch kp/ki x2": {"gains": dataclasses.replace(_G, pitch_kp=2 * _G.pitch_kp, pitch_ki=2 * _G.pitch_ki)},
    "companion velocity loop tau 0.5 s": {"vel_tau_s": 0.5},
    "follower L 1 s": {"lookahead_s": 1.0},
    "companion at 4 Hz": {"dt_cmd_s": 0.25},
    "calm (no turbulence)": {"env": EnvironmentSpec()},
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sitl.gust_probe", description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--duration", type=float, default=200.0)
    ap.add_argument("--variants", default="", help="comma-separated names (default: all)")
    a = ap.parse_args(argv)
    names = [v.strip() for v in a.variants.split(",") if v.strip()] or list(VARIANTS)
    print("| variant | mean |u - u_ie| m (95 % CI) | per seed m | RMS along / cross / up m |")
    print("|---|---|---|---|")
    for name in names:
        rows = [fly(s, duration_s=a.duration, **VARIANTS[name]) for s in range(a.seeds)]
        m = np.array([r["mean_m"] for r in rows])
        h = stats.t.ppf(0.975, m.size - 1) * m.std(ddof=1) / math.sqrt(m.size) if m.size > 1 else math.nan
        comp = " / ".join(f"{np.mean([r[k] for r in rows]):.2f}" for k in ("rms_along_m", "rms_cross_m", "rms_up_m"))
        print(f"| {name} | {m.mean():.3f} (+- {h:.3f}) | {', '.join(f'{x:.2f}' for x in m)} | {comp} |", flush=True)
    return 0


__all__ = ["TURBULENCE", "VARIANTS", "fly", "main"]

if __name__ == "__main__":
    sys.exit(main())
