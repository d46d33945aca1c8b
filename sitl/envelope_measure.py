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
from companion.envelope import AircraftEnvelope, envelope_path, packaged_envelope_path, save_envelope
from sitl.jsbsim_sim import InitialCondition, JsbsimSim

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
        cl_alpha_per_rad=p["cl_alpha_per_rad"], source="analytic")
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


#: Altitude of the measurement flights (ENU z above the 0 m origin), m: low, so that the
#: density is within 0.3 % of the sea-level value the envelope assumes.
MEASURE_ALT_M = 30.0


#: Time at full throttle before the thrust is read (constant-power motor: the propeller
#: spin-up time constant is about 0.4 s), s.
THRUST_SETTLE_S = 1.5


def _bisect(ok, lo: float, hi: float, tol: float) -> float:
    """Largest x in [lo, hi] with ok(x) (ok(lo) must hold and ok monotone)."""
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if ok(mid):
            lo = mid
        else:
            hi = mid
    return lo


def measure_envelope(name: str = "skyweave_uav", progress: bool = False, p=PARAMS
                     ) -> tuple[AircraftEnvelope, dict]:
    """Fly the JSBSim model and measure the envelope (trim sweeps, full-throttle runs).

    * stall speed: the lowest airspeed at which the model trims in level flight
      (the elevator reaches its limit before C_L,max here, so this is the
      minimum steady flight speed); ``cl_max`` is the C_L that speed implies.
    * trim throttle / pitch / alpha at 1.3 V_s, the cruise speed and 30 m/s (plus
      intermediate speeds up to the maximum, for interpolation).
    * maximum level speed: highest airspeed with a level trim at throttle <= 1.
    * climb rate: the steepest full-throttle trim (flight-path bisection) at
      airspeeds between 1.3 V_s and the cruise speed; the best is reported.
    * idle sink rate at cruise: the flight path at which the trim throttle is 0.
    * maximum sustained bank / load factor: steepest coordinated level turn the
      JSBSim turn trim finds at the cruise speed (throttle <= 1).
    * full-throttle thrust vs airspeed: throttle 1 from a level trim, thrust read
      after ``THRUST_SETTLE_S`` (the propeller has spun up; the airspeed of that instant
      is used); the zero-airspeed value comes from the propeller tables at full power.
    """
    from tqdm import tqdm  # noqa: PLC0415


    sim = JsbsimSim(name)
    alt = MEASURE_ALT_M
    steps = ["stall", "max speed", "trim", "climb", "sink", "turn", "thrust"]
    bar = tqdm(total=len(steps), disable=not progress, desc="envelope")

    def trims(v, gamma=0.0, bank=0.0):
        return sim.try_trim(InitialCondition((0.0, 0.0, alt), 0.0, v, gamma), bank)

    vs = _bisect(lambda v: trims(v) is None, 5.0, 25.0, 0.02)  # largest untrimmable
    vs = vs + 0.02
    if trims(vs) is None:
        vs += 0.05
    tr_s = trims(vs)
    rho = float(sim.get_property("atmosphere/rho-slugs_ft3")) * 515.378818
    bar.update()
    vmax = _bisect(lambda v: trims(v) is not None, p["cruise_airspeed_mps"], 60.0, 0.02)
    bar.update()
    w = p["mass_kg"] * GRAVITY_MPS2
    s = p["wing_area_m2"]
    cl_max_eff = 2 * w / (rho * s * vs * vs)
    vmin = p["min_airspeed_factor"] * vs
    # the 3 reported speeds (1.3 V_s, cruise, 30 m/s) plus intermediate points so that the
    # trim alpha used by companion.setpoint interpolates well up to the maximum speed
    trim_v = sorted({round(v, 3) for v in (vmin, 0.5 * (vmin + p["cruise_airspeed_mps"]), p["cruise_airspeed_mps"],
                                          27.5, 30.0, 32.5, vmax - 0.3)})
    trim_thr, trim_pitch, trim_alpha = [], [], []
    for v in trim_v:
        tr = trims(v)
        if tr is None:
            raise RuntimeError(f"measure_envelope: no level trim at {v} m/s")
        trim_thr.append(tr.throttle)
        trim_pitch.append(tr.pitch_rad)
        trim_alpha.append(tr.alpha_rad)
    bar.update()
    best = (0.0, 0.0)
    for v in np.linspace(vmin, p["cruise_airspeed_mps"], 5):
        g = _bisect(lambda gm: trims(v, gm) is not None, 0.0, math.radians(19.9), 1e-4)
        roc = v * math.sin(g)
        if roc > best[0]:
            best = (roc, float(v))
    bar.update()
    vc = p["cruise_airspeed_mps"]
    g_idle = _bisect(lambda gm: (trims(vc, -gm) or None) is not None, 0.0, math.radians(19.9), 1e-4)
    sink = vc * math.sin(g_idle)
    bar.update()
    bank = _bisect(lambda b: trims(vc, 0.0, b) is not None, 0.0, math.radians(80.0), 1e-3)
    trims(vc, 0.0, bank)
    n_sus = float(sim.get_property("accelerations/Nz"))
    bar.update()
    pairs = []
    for v_trim in sorted({round(min(max(v, vs + 0.5), vmax - 0.5), 2)
                          for v in [vs + 0.5, 20.0, 25.0, 30.0, 35.0]}):
        if trims(v_trim) is None:
            continue
        sim.set_controls(throttle=1.0)
        st = sim.step(int(round(THRUST_SETTLE_S * sim.rate_hz)))
        if not pairs or st.airspeed_mps > pairs[-1][0] + 0.1:
            pairs.append((st.airspeed_mps, st.thrust_n))
    sv = np.array([q[0] for q in pairs])
    st_n = np.array([q[1] for q in pairs])
    # zero-speed thrust from the propeller's own C_T(0) at the power-limited rpm (JSBSim tables)
    t0 = prop_thrust_n(0.0, p["motor_power_w"], p, rho)
    tab_v = np.concatenate([[0.0], sv])
    tab_t = np.concatenate([[t0], st_n])
    bar.update()
    bar.close()
    env = AircraftEnvelope(
        name=name, mass_kg=p["mass_kg"], wing_area_m2=s, wing_span_m=p["wing_span_m"],
        mean_chord_m=p["mean_chord_m"], air_density_kgpm3=rho, cl_max=cl_max_eff, cd0=p["cd0"],
        k_induced=k_induced(p), stall_speed_mps=vs, min_airspeed_mps=vmin, max_airspeed_mps=vmax,
        cruise_airspeed_mps=vc, max_bank_rad=p["max_bank_rad"], max_load_factor=p["max_load_factor"],
        min_load_factor=p["min_load_factor"], max_thrust_n=float(t0), max_climb_rate_mps=best[0],
        max_sink_rate_mps=sink, max_sustained_bank_rad=bank, max_sustained_load_factor=n_sus,
        thrust_table_airspeed_mps=tab_v, max_thrust_table_n=tab_t, trim_airspeed_mps=trim_v,
        trim_throttle=trim_thr, trim_pitch_rad=trim_pitch, trim_alpha_rad=trim_alpha,
        cl_alpha_per_rad=p["cl_alpha_per_rad"], source="jsbsim")
    extra = {"comment": f"measured from the JSBSim model aircraft/{name} by scripts/aircraft_envelope.py "
                        f"at {alt:.0f} m (density {rho:.4f} kg/m^3); stall = minimum trimmable level "
                        "speed (elevator-limited), cl_max the C_L it implies; static thrust from the "
                        "propeller tables at the motor's power",
             "measured": {"stall_trim_alpha_deg": math.degrees(tr_s.alpha_rad) if tr_s else float("nan"),
                          "stall_trim_elevator_norm": tr_s.elevator_trim_norm if tr_s else float("nan"),
                          "best_climb_airspeed_mps": best[1],
                          "idle_glide_angle_deg": math.degrees(g_idle),
                          "sustained_turn_airspeed_mps": vc}}
    return env, extra


def main(argv: list[str] | None = None) -> int:
    """``scripts/aircraft_envelope.py`` / ``skyweave envelope``: measure, print, write envelope.json."""
    import argparse  # noqa: PLC0415
    from pathlib import Path  # noqa: PLC0415


    ap = argparse.ArgumentParser(prog="aircraft_envelope",
                                 description="Measure the flight envelope of the Skyweave JSBSim UAV "
                                             "and write aircraft/<name>/envelope.json")
    ap.add_argument("--aircraft", default="skyweave_uav", help="aircraft folder name under aircraft/")
    ap.add_argument("--analytic", action="store_true",
                    help="compute from the published parameters instead of flying the JSBSim model")
    ap.add_argument("--no-write", action="store_true", help="print the table only")
    ap.add_argument("--out", default=None, help="output JSON path (default aircraft/<name>/envelope.json)")
    args = ap.parse_args(argv)
    if args.analytic:
        env, extra = analytic_envelope(args.aircraft)
    else:
        env, extra = measure_envelope(args.aircraft, progress=True)
    print(format_table(env, extra))
    if not args.no_write:
        out = Path(args.out) if args.out else envelope_path(args.aircraft)
        save_envelope(env, out, extra)
        print(f"wrote {out}")
        if not args.out:        # and the copy an installed companion reads (companion/envelopes/)
            save_envelope(env, packaged_envelope_path(args.aircraft), extra)
            print(f"wrote {packaged_envelope_path(args.aircraft)}")
    return 0
