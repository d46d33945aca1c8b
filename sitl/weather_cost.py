"""CPU cost of each weather feature in the SITL autopilot's flight model (issue 15, real-time factor).

``python -m sitl.weather_cost [--steps N] [--reps R]`` steps one trimmed JSBSim aircraft
(:func:`sitl.autopilot.make_flight` wrapped by :func:`sitl.weather.environment_flight`, exactly what
the autopilot process flies) with a constant "level" target, in each of :data:`FEATURES`: calm, the
steady wind of ``fixedwing_wind`` (after its ramp), its Milspec turbulence, its navigation errors
(1 m GPS noise at 5 Hz, 0.9 common) and all of them (``fixedwing_wind``'s own ``[environment]``).
Repetitions are interleaved (feature by feature, ``reps`` rounds) so that the machine's load hits
every feature alike; each round times ``steps`` physics steps (``state()`` + ``step()``, 120 Hz) with
``time.process_time`` (this process's CPU, s). Prints per feature the median and minimum CPU us per
step and the median's difference to calm. The autopilot process adds to this what every mission has
(MAVLink streams, lockstep) plus, with navigation errors, the SIM_STATE truth stream (10 Hz).
A heavy command if ``steps * reps`` is large (JSBSim): run it under the shared lock.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import time

from companion.environment import EnvironmentSpec
from companion.scenario import load_scenario
from sitl.autopilot import make_flight
from sitl.mavlink_surface import NavTarget
from sitl.weather import environment_flight

#: one JSBSim physics step, s (PHYSICS_RATE_HZ)
DT_S: float = 1.0 / 120.0
#: steps flown before timing (past fixedwing_wind's 5 s wind ramp)
WARMUP_STEPS: int = 720


def features(scenario: str = "fixedwing_wind") -> dict[str, EnvironmentSpec | None]:
    """Feature name -> ``[environment]`` with only that feature of ``scenario``'s (None: calm)."""
    env = load_scenario(scenario).environment
    calm = EnvironmentSpec()
    return {
        "calm": None,
        "steady wind": dataclasses.replace(calm, wind_speed_mps=env.wind_speed_mps, wind_from_deg=env.wind_from_deg,
                                           wind_up_mps=env.wind_up_mps, wind_ramp_s=env.wind_ramp_s),
        "turbulence": dataclasses.replace(calm, turbulence=env.turbulence, turbulence_severity=env.turbulence_severity,
                                          turbulence_wind_20ft_mps=env.turbulence_wind_20ft_mps),
        "navigation errors": dataclasses.replace(calm, gps_noise_m=env.gps_noise_m, gps_hz=env.gps_hz,
                                                 gps_common_fraction=env.gps_common_fraction),
        f"all ({scenario})": env,
    }


def step_costs_us(envs: dict, steps: int = 2400, reps: int = 5, seed: int = 7) -> dict[str, list[float]]:
    """CPU us per physics step of each flight in ``envs``, ``reps`` interleaved rounds of ``steps``."""
    target = NavTarget(kind="level", armed=True, alt_m=100.0, airspeed_mps=25.0, throttle=0.5)
    flights = {}
    for name, env in envs.items():
        f = environment_flight(make_flight("jsbsim", (0.0, 0.0, 100.0), 0.0, 25.0, DT_S, seed), env, seed,
                               "jsbsim", mission_seed=0)
        for _ in range(WARMUP_STEPS):
            f.state()
            f.step(target)
        flights[name] = f
    out: dict[str, list[float]] = {name: [] for name in envs}
    for _ in range(reps):
        for name, f in flights.items():
            state, step = f.state, f.step
            c0 = time.process_time()
            for _ in range(steps):
                state()
                step(target)
            out[name].append(1e6 * (time.process_time() - c0) / steps)
    return out


def table(costs: dict[str, list[float]]) -> str:
    base = statistics.median(costs["calm"])
    lines = ["| feature | CPU us per physics step, median (min) | vs calm, median |", "|---|---:|---:|"]
    for name, v in costs.items():
        m = statistics.median(v)
        lines.append(f"| {name} | {m:.1f} ({min(v):.1f}) | {m - base:+.1f} us ({100 * (m / base - 1):+.0f} %) |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sitl.weather_cost", description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="fixedwing_wind")
    ap.add_argument("--steps", type=int, default=2400, help="physics steps per round (default %(default)s)")
    ap.add_argument("--reps", type=int, default=5, help="interleaved rounds (default %(default)s)")
    a = ap.parse_args(argv)
    if a.steps < 1 or a.reps < 1:
        ap.error("--steps / --reps: must be >= 1")
    print(table(step_costs_us(features(a.scenario), a.steps, a.reps)))
    return 0


__all__ = ["features", "main", "step_costs_us", "table"]

if __name__ == "__main__":
    sys.exit(main())
