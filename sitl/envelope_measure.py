"""Envelope of the Skyweave UAV: closed-form from the parameters, or measured in JSBSim.

``analytic_envelope()`` evaluates the published parameters (the Aerosonde set of
Beard & McLain, "Small Unmanned Aircraft", with the Skyweave stall and motor
choices documented in ``aircraft/README.md``) with the same propeller tables
and drag polar as the JSBSim model. ``measure_envelope()`` flies the JSBSim
model itself (trim sweeps, full-throttle runs, turns) and returns measured
figures. Both return ``(AircraftEnvelope, extra)`` where ``extra`` holds the
``comment`` and ``measured`` keys written alongside into envelope.json.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import brentq

from companion.constants import AIR_DENSITY_SEA_LEVEL_KGPM3, GRAVITY_MPS2
from companion.envelope import AircraftEnvelope

#: Parameters of the model (must equal the values in aircraft/skyweave_uav/*.xml and
#: aircraft/engine/*.xml; test_jsbsim_model checks the JSBSim model against them).
PARAMS = {
    "mass_kg": 11.0,                 # Beard & McLain Aerosonde
    "wing_area_m2": 0.55,
    "wing_span_m": 2.8956,
    "mean_chord_m": 0.18994,
    "cl0": 0.23,
    "cl_alpha_per_rad": 5.61,
    "cd0": 0.043,
    "oswald_e": 0.9,
    "cl_max": 1.40,                  # Skyweave choice (Beard's blended model peaks near 2.6)
    "motor_power_w": 800.0,          # Skyweave choice: constant-power electric motor
    "prop_diameter_m": 20 * 0.0254,  # Beard & McLain: 20 in
    # Beard & McLain quadratic fits vs advance ratio J = V/(n D)
    "ct": (0.09357, -0.06044, -0.1079),
    "cq": (0.005230, 0.004970, -0.01664),
    "max_bank_rad": math.radians(45.0),   # ArduPlane default roll limit (LIM_ROLL_CD 4500)
    "max_load_factor": 2.5,               # Skyweave command limit (structural margin)
    "min_load_factor": 0.0,
    "cruise_airspeed_mps": 25.0,          # Beard & McLain Va0
    "min_airspeed_factor": 1.3,           # operational minimum = 1.3 x stall
}


def k_induced(p=PARAMS) -> float:
    """Induced-drag factor k = 1/(pi e AR), AR = b^2/S."""
    ar = p["wing_span_m"] ** 2 / p["wing_area_m2"]
    return 1.0 / (math.pi * p["oswald_e"] * ar)


def _poly(c, j):
    return c[0] + c[1] * j + c[2] * j * j


def prop_thrust_n(airspeed_mps: float, power_w: float, p=PARAMS, rho=AIR_DENSITY_SEA_LEVEL_KGPM3) -> float:
    """Steady thrust of the fixed-pitch propeller absorbing ``power_w`` at ``airspeed_mps``.

    Solves P = rho n^3 D^5 C_P(J) for the revolutions n (1/s), C_P = 2 pi C_Q,
    then T = rho n^2 D^4 C_T(J) (JSBSim's FGPropeller steady state).
    """
    d = p["prop_diameter_m"]
    cp = tuple(2 * math.pi * c for c in p["cq"])
    if power_w <= 0:
        return 0.0
    v = max(airspeed_mps, 0.0)

    def f(n):
        return rho * n ** 3 * d ** 5 * _poly(cp, v / (n * d)) - power_w

    # C_P(J) = 0 at the windmill advance ratio j0: search n above v / (j0 d)
    a, b, c = cp[2], cp[1], cp[0]
    j0 = (-b - math.sqrt(b * b - 4 * a * c)) / (2 * a)
    lo = max(1e-3, v / (d * j0) * (1 + 1e-12))
    n = brentq(f, lo, 2000.0)
    return rho * n * n * d ** 4 * _poly(p["ct"], v / (n * d))


def drag_n(v, n, p=PARAMS, rho=AIR_DENSITY_SEA_LEVEL_KGPM3):
    q = 0.5 * rho * v * v
    cl = n * p["mass_kg"] * GRAVITY_MPS2 / (q * p["wing_area_m2"])
    return q * p["wing_area_m2"] * (p["cd0"] + k_induced(p) * cl * cl)


def analytic_envelope(name: str = "skyweave_uav", p=PARAMS) -> tuple[AircraftEnvelope, dict]:
    """Closed-form envelope from the parameters (sea-level ISA, steady flight)."""
    rho = AIR_DENSITY_SEA_LEVEL_KGPM3
    w = p["mass_kg"] * GRAVITY_MPS2
    s = p["wing_area_m2"]
    vs = math.sqrt(2 * w / (rho * s * p["cl_max"]))
    vmin = p["min_airspeed_factor"] * vs
    pw = p["motor_power_w"]
    # max level speed: T_max(V) = D(V, n=1)
    vmax_level = brentq(lambda v: prop_thrust_n(v, pw, p) - drag_n(v, 1.0, p), 20.0, 80.0)
    vs_tab = np.array([0.0, 10.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0])
    t_tab = np.array([prop_thrust_n(v, pw, p) for v in vs_tab])
    trim_v = np.array([vmin, p["cruise_airspeed_mps"], 0.5 * (p["cruise_airspeed_mps"] + vmax_level)])
    trim_thr, trim_alpha = [], []
    for v in trim_v:
        d = drag_n(v, 1.0, p)
        # throttle = power fraction giving T = D
        thr = brentq(lambda x: prop_thrust_n(v, x * pw, p) - d, 1e-4, 1.0)
        cl = w / (0.5 * rho * v * v * s)
        trim_thr.append(thr)
        trim_alpha.append((cl - p["cl0"]) / p["cl_alpha_per_rad"])
    # climb rate: max over V of (T - D) V / W
    grid = np.linspace(vmin, vmax_level, 60)
    roc = [(prop_thrust_n(v, pw, p) - drag_n(v, 1.0, p)) * v / w for v in grid]
    i = int(np.argmax(roc))
    # sustained turn at cruise: largest n with T_max = D(n), capped by stall and structure
    vc = p["cruise_airspeed_mps"]
    q = 0.5 * rho * vc * vc
    tmax = prop_thrust_n(vc, pw, p)
    n_power = math.sqrt(max((tmax / (q * s) - p["cd0"]) / k_induced(p), 0.0)) * q * s / w
    n_stall = p["cl_max"] * q * s / w
    n_sus = min(n_power, n_stall, p["max_load_factor"])
    sink = drag_n(vc, 1.0, p) * vc / w
    env = AircraftEnvelope(
        name=name, mass_kg=p["mass_kg"], wing_area_m2=s, wing_span_m=p["wing_span_m"],
        mean_chord_m=p["mean_chord_m"], air_density_kgpm3=rho, cl_max=p["cl_max"], cd0=p["cd0"],
        k_induced=k_induced(p), stall_speed_mps=vs, min_airspeed_mps=vmin,
        max_airspeed_mps=vmax_level, cruise_airspeed_mps=vc, max_bank_rad=p["max_bank_rad"],
        max_load_factor=p["max_load_factor"], min_load_factor=p["min_load_factor"],
        max_thrust_n=float(t_tab[0]), max_climb_rate_mps=float(roc[i]), max_sink_rate_mps=sink,
        max_sustained_bank_rad=math.acos(1.0 / n_sus), max_sustained_load_factor=n_sus,
        thrust_table_airspeed_mps=vs_tab, max_thrust_table_n=t_tab, trim_airspeed_mps=trim_v,
        trim_throttle=trim_thr, trim_pitch_rad=trim_alpha, trim_alpha_rad=trim_alpha,
        source="analytic")
    extra = {"comment": "analytic: closed form from the parameters in sitl/envelope_measure.py "
                        "(sea-level ISA, steady flight, trim pitch = alpha); replace by "
                        "scripts/aircraft_envelope.py measurements",
             "measured": {"best_climb_airspeed_mps": float(grid[i]),
                          "sustained_turn_airspeed_mps": vc}}
    return env, extra


def format_table(env: AircraftEnvelope, extra: dict | None = None) -> str:
    """Human-readable envelope table (markdown)."""
    rows = [
        ("source", env.source, ""),
        ("mass", f"{env.mass_kg:.2f}", "kg"),
        ("wing area / span / chord", f"{env.wing_area_m2:.3f} / {env.wing_span_m:.3f} / {env.mean_chord_m:.3f}", "m^2 / m / m"),
        ("drag polar C_D0, k", f"{env.cd0:.4f}, {env.k_induced:.4f}", ""),
        ("C_L,max", f"{env.cl_max:.3f}", ""),
        ("stall speed (1 g, level)", f"{env.stall_speed_mps:.2f}", "m/s"),
        ("min operational airspeed", f"{env.min_airspeed_mps:.2f}", "m/s"),
        ("cruise airspeed", f"{env.cruise_airspeed_mps:.2f}", "m/s"),
        ("max level airspeed (full throttle)", f"{env.max_airspeed_mps:.2f}", "m/s"),
        ("static thrust (full throttle)", f"{env.max_thrust_n:.1f}", "N"),
        ("max climb rate", f"{env.max_climb_rate_mps:.2f}", "m/s"),
        ("idle sink rate at cruise", f"{env.max_sink_rate_mps:.2f}", "m/s"),
        ("max sustained load factor (cruise)", f"{env.max_sustained_load_factor:.2f}", ""),
        ("max sustained bank (cruise)", f"{math.degrees(env.max_sustained_bank_rad):.1f}", "deg"),
        ("command limits: bank / n", f"{math.degrees(env.max_bank_rad):.0f} deg / [{env.min_load_factor:.2f}, {env.max_load_factor:.2f}]", ""),
    ]
    for v, thr, th, al in zip(env.trim_airspeed_mps, env.trim_throttle, env.trim_pitch_rad, env.trim_alpha_rad):
        rows.append((f"trim at {v:.1f} m/s: throttle / pitch / alpha",
                     f"{thr:.3f} / {math.degrees(th):.2f} / {math.degrees(al):.2f}", "- / deg / deg"))
    rows.append(("max thrust table (V m/s: N)",
                 ", ".join(f"{v:.0f}: {t:.1f}" for v, t in zip(env.thrust_table_airspeed_mps, env.max_thrust_table_n)), ""))
    if extra and extra.get("measured"):
        for k, v in extra["measured"].items():
            rows.append((k, f"{v:.3f}" if isinstance(v, float) else str(v), ""))
    w = max(len(r[0]) for r in rows)
    out = [f"| {'quantity'.ljust(w)} | value | unit |", f"|{'-' * (w + 2)}|---|---|"]
    out += [f"| {a.ljust(w)} | {b} | {c} |" for a, b, c in rows]
    return "\n".join(out)


def measure_envelope(name: str = "skyweave_uav", progress: bool = False):
    """Fly the JSBSim model and measure the envelope (implemented with the model)."""
    raise NotImplementedError("JSBSim measurement not implemented yet; use --analytic")
