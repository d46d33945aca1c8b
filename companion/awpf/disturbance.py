"""Disturbances of the ``fixedwing`` training environment (issue 15 item 3): wind, turbulence, navigation
errors and autopilot lag, drawn per episode from a seeded generator (pure numpy).

Why the in-process ``fixedwing`` point mass (``companion.awpf.fixedwing``) and not JSBSim in-process:
one training seed must stay <= 15 min on this shared 2-core machine; the point mass runs the 10 Hz
control loop at ~100-200 steps/s with DDPG updates (20 000 steps per seed in ~3-6 min), JSBSim's
120 Hz flight model with the ArduPlane-like loops would take the whole budget for the simulation
alone. The gap is measured instead (docs/bench/awpf_disturbed.md, "sim-to-SITL").

Model, per episode (all ranges uniform; :class:`DisturbanceSpec` holds them, :meth:`DisturbanceSpec.draw`
returns one :class:`DisturbanceDraw`):

* **steady wind** ``w`` (ENU m/s): speed in ``wind_speed_mps`` (0-6 m/s: ``fixedwing_wind``'s 6 m/s),
  direction uniform in [-pi, pi). The point mass flies in the air mass: ground velocity = air
  velocity + ``w`` + gust. The autopilot knows ``w`` (its wind estimate) and turns the ground-velocity
  command into an air-velocity command ``v_air_c = v_c - w`` (the crab), as ArduPlane's wind-aware
  navigation does; it does not know the gust.
* **turbulence**: a first-order Gauss-Markov gust per axis, ``g(k+1) = a g(k) + s sqrt(1 - a^2) n``,
  ``a = exp(-dt V / L)``, ``n ~ N(0, 1)``, ``g(0) ~ N(0, s^2)``, with ``V`` = 25 m/s and the MIL-F-8785C
  low-altitude (Dryden) scales at h = 100 m (the missions' altitude) for "moderate" (wind at 20 ft
  W20 = 15.24 m/s, the ``fixedwing_wind`` / JSBSim Milspec setting): ``s_w = 0.1 W20 = 1.52 m/s``,
  ``s_u = s_v = s_w / (0.177 + 0.000823 h_ft)^0.4 = 2.10 m/s``, ``L_w = h = 100 m``,
  ``L_u = L_v = h / (0.177 + 0.000823 h_ft)^1.2 = 263 m``. Each episode scales the three sigmas by a
  severity factor in ``turbulence_scale`` (0-1: calm to moderate). Dryden's longitudinal spectrum is
  exactly first order; its lateral and vertical ones are second order with the same variance and
  length scale, so here they are approximated by first-order processes (stated deviation).
* **navigation errors** (GPS-like, at ``gps_hz`` = 5 Hz as ``fixedwing_wind``): fix position = truth +
  bias + white noise (per axis; bias sigma in ``gps_bias_m``, noise sigma in ``gps_noise_m``, each
  drawn per episode in 0-1 m), fix velocity = truth + N(0, s_v^2) (``vel_noise_mps``, 0-0.3 m/s);
  between fixes the estimate is dead-reckoned on the last fix, ``p = p_n + v_n (t - t_n)``
  (``sitl.navigation``'s model without the random walk and the latency).
* **autopilot lag**: the velocity loop's time constant in ``loop_tau_s`` (0.7-1.5 s, the SITL's 1 s in
  the middle) and a transport delay of the command in ``command_delay_s`` (0-0.3 s, whole control
  cycles: MAVLink and the autopilot's scheduling).

The reward and the following error are computed on the TRUE state; the policy (and every baseline
follower) sees only the navigation estimate.
"""

from __future__ import annotations

import collections
from dataclasses import dataclass

import numpy as np

from companion import kinetics as K

#: Milspec / Dryden "moderate" at 100 m AGL (module doc), m/s and m.
MODERATE_SIGMA_UV_MPS: float = 2.10
MODERATE_SIGMA_W_MPS: float = 1.52
MODERATE_LENGTH_UV_M: float = 263.0
MODERATE_LENGTH_W_M: float = 100.0
#: Airspeed that turns the length scales into time constants, m/s.
GUST_REFERENCE_AIRSPEED_MPS: float = 25.0


def _range(name: str, r) -> tuple[float, float]:
    lo, hi = (float(x) for x in r)
    if not (np.isfinite(lo) and np.isfinite(hi) and 0.0 <= lo <= hi):
        raise ValueError(f"DisturbanceSpec.{name}: need 0 <= low <= high, got {r!r}")
    return lo, hi


@dataclass(frozen=True)
class DisturbanceDraw:
    """One episode's disturbance (see module doc): wind ``[3]`` ENU m/s, gust sigmas ``[3]`` m/s and time
    constants ``[3]`` s, GPS bias ``[3]`` m and noise sigma m, velocity noise sigma m/s, loop tau s,
    command delay in control cycles."""

    wind_enu_mps: np.ndarray
    gust_sigma_mps: np.ndarray
    gust_tau_s: np.ndarray
    gps_bias_m: np.ndarray
    gps_noise_m: float
    vel_noise_mps: float
    loop_tau_s: float
    delay_steps: int


@dataclass(frozen=True)
class DisturbanceSpec:
    """Per-episode ranges of the disturbances (module doc); every range ``(low, high)``, uniform."""

    wind_speed_mps: tuple[float, float] = (0.0, 6.0)
    turbulence_scale: tuple[float, float] = (0.0, 1.0)
    gps_bias_m: tuple[float, float] = (0.0, 1.0)
    gps_noise_m: tuple[float, float] = (0.0, 1.0)
    vel_noise_mps: tuple[float, float] = (0.0, 0.3)
    loop_tau_s: tuple[float, float] = (0.7, 1.5)
    command_delay_s: tuple[float, float] = (0.0, 0.3)
    gps_hz: float = 5.0

    def __post_init__(self) -> None:
        for name in ("wind_speed_mps", "turbulence_scale", "gps_bias_m", "gps_noise_m", "vel_noise_mps",
                     "loop_tau_s", "command_delay_s"):
            _range(name, getattr(self, name))
        if self.loop_tau_s[0] <= 0:
            raise ValueError(f"DisturbanceSpec.loop_tau_s: must be > 0, got {self.loop_tau_s!r}")
        if not (np.isfinite(self.gps_hz) and self.gps_hz > 0):
            raise ValueError(f"DisturbanceSpec.gps_hz: must be > 0, got {self.gps_hz!r}")

    def draw(self, rng: np.random.Generator, dt_s: float) -> DisturbanceDraw:
        """One episode's :class:`DisturbanceDraw` (a fixed number of draws from ``rng``)."""
        u = rng.uniform(size=8)
        lerp = lambda r, x: r[0] + (r[1] - r[0]) * x  # noqa: E731
        speed, az = lerp(self.wind_speed_mps, u[0]), -np.pi + 2 * np.pi * u[1]
        sev = lerp(self.turbulence_scale, u[2])
        bias = rng.normal(0.0, 1.0, 3) * lerp(self.gps_bias_m, u[3])
        sig = sev * np.array([MODERATE_SIGMA_UV_MPS, MODERATE_SIGMA_UV_MPS, MODERATE_SIGMA_W_MPS])
        tau = np.array([MODERATE_LENGTH_UV_M, MODERATE_LENGTH_UV_M, MODERATE_LENGTH_W_M]) / GUST_REFERENCE_AIRSPEED_MPS
        return DisturbanceDraw(
            wind_enu_mps=np.array([speed * np.cos(az), speed * np.sin(az), 0.0]), gust_sigma_mps=sig,
            gust_tau_s=tau, gps_bias_m=bias, gps_noise_m=float(lerp(self.gps_noise_m, u[4])),
            vel_noise_mps=float(lerp(self.vel_noise_mps, u[5])), loop_tau_s=float(lerp(self.loop_tau_s, u[6])),
            delay_steps=int(round(lerp(self.command_delay_s, u[7]) / dt_s)))


#: Named presets (``DdpgConfig.disturbance``): ``fixedwing_wind`` = the ranges of the module doc.
PRESETS: dict[str, DisturbanceSpec] = {"fixedwing_wind": DisturbanceSpec()}


def gust_step(g_mps: np.ndarray, sigma_mps: np.ndarray, tau_s: np.ndarray, dt_s: float,
              noise: np.ndarray) -> np.ndarray:
    """First-order Gauss-Markov gust step ``g' = a g + s sqrt(1 - a^2) n``, ``a = exp(-dt/tau)``; ``[P, 3]`` m/s."""
    a = np.exp(-dt_s / tau_s)
    return a * g_mps + sigma_mps * np.sqrt(1.0 - a * a) * noise


class NavEstimate:
    """GPS-like estimate of one or more UAVs (module doc): fixes every ``1/gps_hz`` s, dead reckoning between."""

    def __init__(self, draw: DisturbanceDraw, gps_hz: float, rng: np.random.Generator) -> None:
        self.d, self.period_s, self.rng = draw, 1.0 / gps_hz, rng
        self.next_fix_s = 0.0
        self.fix_pos = self.fix_vel = None
        self.fix_t = 0.0

    def update(self, t_s: float, pos_m: np.ndarray, vel_mps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Estimate ``(pos [P, 3] m, vel [P, 3] m/s)`` at ``t_s`` from the true state at ``t_s``."""
        if self.fix_pos is None or t_s >= self.next_fix_s - 1e-9:
            n = pos_m.shape
            self.fix_pos = pos_m + self.d.gps_bias_m + self.d.gps_noise_m * self.rng.normal(0.0, 1.0, n)
            self.fix_vel = vel_mps + self.d.vel_noise_mps * self.rng.normal(0.0, 1.0, n)
            self.fix_t = t_s
            self.next_fix_s = t_s + self.period_s
        return self.fix_pos + self.fix_vel * (t_s - self.fix_t), self.fix_vel.copy()


class DisturbedFixedWing:
    """:class:`companion.awpf.fixedwing.FixedWingDynamics` in wind and turbulence, with a lagged, delayed
    autopilot; ``pos``/``vel`` are the TRUE ground state ``[P, 3]``; :meth:`measured` the estimate."""

    def __init__(self, inner, spec: DisturbanceSpec, rng_source) -> None:
        """``rng_source()`` -> the generator the episode's disturbance is drawn from at each :meth:`reset`
        (the environment's ``np_random``, after it drew the path and the start)."""
        self.inner, self.spec, self.rng_source = inner, spec, rng_source
        self.dt_s = inner.dt_s
        self.max_speed_mps = inner.max_speed_mps
        self.draw = None

    def reset(self, pos_enu_m: np.ndarray, vel_enu_mps: np.ndarray) -> None:
        """Start at ``pos`` with AIR velocity ``vel`` ``[P, 3]`` (ground velocity = it + wind) and draw the
        episode's disturbance."""
        rng = self.rng_source()
        self.draw = self.spec.draw(rng, self.dt_s)
        self.rng = np.random.default_rng(rng.integers(0, 2**63))
        self.inner.loop_tau_s = self.draw.loop_tau_s
        pos = np.asarray(pos_enu_m, dtype=np.float64).reshape(-1, 3)
        self.gust = self.draw.gust_sigma_mps * self.rng.normal(0.0, 1.0, pos.shape)
        self.queue = collections.deque()
        self.nav = NavEstimate(self.draw, self.spec.gps_hz, self.rng)
        self.t_s = 0.0
        self.inner.reset(pos, np.asarray(vel_enu_mps, dtype=np.float64).reshape(-1, 3))
        self.measured()

    @property
    def wind_now(self) -> np.ndarray:
        return self.draw.wind_enu_mps + self.gust

    @property
    def pos(self) -> np.ndarray:
        return self.inner.pos

    @property
    def vel(self) -> np.ndarray:
        return self.inner.vel + self.wind_now

    def measured(self) -> tuple[np.ndarray, np.ndarray]:
        """Navigation estimate ``(pos, vel)`` ``[P, 3]`` at the current time (refreshed at fixes)."""
        self.est = self.nav.update(self.t_s, self.pos, self.vel)
        return self.est

    def __getattr__(self, name):   # counters of the inner dynamics (saturations, commands, ...)
        if name == "inner":
            raise AttributeError(name)
        return getattr(self.inner, name)

    def step(self, v_cmd_enu_mps: np.ndarray) -> None:
        """Delay the ground-velocity command, turn it into air velocity with the steady wind, fly one cycle."""
        self.queue.append(np.asarray(v_cmd_enu_mps, dtype=np.float64).reshape(-1, 3))
        cmd = self.queue[0] if len(self.queue) > self.draw.delay_steps else self.vel
        if len(self.queue) > self.draw.delay_steps:
            self.queue.popleft()
        w = self.wind_now.copy()
        self.inner.step(cmd - self.draw.wind_enu_mps)
        self.gust = gust_step(self.gust, self.draw.gust_sigma_mps, self.draw.gust_tau_s, self.dt_s,
                              self.rng.normal(0.0, 1.0, self.gust.shape))
        # the air mass moved the aircraft by the mean wind over the cycle (trapezoid)
        self.inner.x[:, K.POSITION] += 0.5 * (w + self.wind_now) * self.dt_s
        self.t_s += self.dt_s
