"""Navigation errors of the SITL autopilot (issue 15 item 2): the ESTIMATED state it reports.

Pure: :func:`nav_step` ``(state, t, true position, true velocity, rng, params) -> estimate``; no
sockets, no JSBSim. The same function serves the autopilot process (:class:`EstimatedFlight`,
wrapped around its flight model in :func:`sitl.weather.environment_flight`) and the in-process
runner (:mod:`sitl.mission.runner`). Truth stays with the flight model / world / referee.

Model (per UAV, ENU metres; parameters from :class:`companion.environment.EnvironmentSpec`,
names after ArduPilot's ``SIM_GPS_*`` where one exists; here every amplitude is a 1-sigma):

* fixes at ``gps_hz`` (``SIM_GPS_HZ``; 0 = every call) on the sample grid ``t_n = n / gps_hz``;
* a fix measures the true state of ``gps_lag_ms`` earlier (``SIM_GPS_LAG_MS``; at the resolution
  of the calls, i.e. the physics step in the autopilot), so the reported state lags the truth;
* fix position = true + bias + walk + white noise: ``bias`` drawn once (N(0, gps_bias_m^2) per
  horizontal axis, N(0, gps_drift_alt_m^2) vertically: ``SIM_GPS_DRIFTALT`` as a constant offset),
  ``walk`` a random walk ``w_n = w_{n-1} + gps_walk_mps sqrt(dt_n) N(0, I)`` (diffuses as
  ``gps_walk_mps sqrt(t)``), noise N(0, gps_noise_m^2) horizontally (``SIM_GPS_NOISE``) and
  N(0, vertical_noise_m^2) vertically;
* fix velocity = true velocity (lagged) + N(0, gps_vel_noise_mps^2) per axis (``SIM_GPS_VERR``);
* optional filter (``nav_filter_tau_s`` = tau > 0), a first-order complementary filter stated as:
  ``a = 1 - exp(-dt/tau)``, ``v_f += a (v_fix - v_f)``, ``p_pred = p_f + v_f dt``,
  ``p_f = p_pred + a (p_fix - p_pred)`` (no lag at constant velocity; noise variance reduced by about
  ``a / (2 - a)``);
* between fixes the estimate is dead-reckoned on the last one: ``p(t) = p_n + v_n (t - t_n)``,
  ``v(t) = v_n`` (what an EKF's IMU prediction gives at this level of fidelity).

Randomness: the generator passed in (the autopilot and the runner draw it with
:func:`navigation_rng`: ``companion.seeds.stream(uav_seed, "navigation")``). With every parameter
zero the estimate is the truth, bit for bit, and no random number is drawn.
"""

from __future__ import annotations

import collections
import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from companion import seeds
from companion.environment import EnvironmentSpec


@dataclass(frozen=True)
class NavParams:
    """Navigation-error parameters in SI units (from :meth:`from_environment`)."""

    noise_m: float = 0.0
    noise_alt_m: float = 0.0
    walk_mps: float = 0.0
    bias_m: float = 0.0
    drift_alt_m: float = 0.0
    vel_noise_mps: float = 0.0
    lag_s: float = 0.0
    hz: float = 0.0
    tau_s: float = 0.0

    @classmethod
    def from_environment(cls, env: EnvironmentSpec) -> "NavParams":
        return cls(env.gps_noise_m, env.vertical_noise_m, env.gps_walk_mps, env.gps_bias_m, env.gps_drift_alt_m,
                   env.gps_vel_noise_mps, env.gps_lag_ms / 1000.0, env.gps_hz, env.nav_filter_tau_s)

    @property
    def exact(self) -> bool:
        return all(getattr(self, f.name) == 0.0 for f in dataclasses.fields(self))


@dataclass
class NavState:
    """The model's memory (mutable; one per UAV)."""

    bias_m: np.ndarray                              #: [3] constant offset
    walk_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    history: collections.deque = field(default_factory=collections.deque)   #: (t, pos, vel) for the lag
    fix_t_s: float = -math.inf                      #: time of the last fix
    fix_pos_m: np.ndarray | None = None
    fix_vel_mps: np.ndarray | None = None
    next_fix_n: int = 0                             #: index of the next fix on the gps_hz grid


def navigation_rng(uav_seed: int) -> np.random.Generator:
    """The navigation-error stream of one autopilot (``uav_seed``: its ``--seed``, i.e.
    ``seeds.child_seed(scenario seed, "sitl", uav_id)``, as the launcher passes it)."""
    return seeds.stream(int(uav_seed) & 0x7FFFFFFF, "navigation")


def nav_init(params: NavParams, rng: np.random.Generator) -> NavState:
    """Initial state: the constant bias drawn (no draw when both bias terms are 0)."""
    if params.bias_m > 0.0 or params.drift_alt_m > 0.0:
        b = rng.standard_normal(3) * np.array([params.bias_m, params.bias_m, params.drift_alt_m])
    else:
        b = np.zeros(3)
    return NavState(bias_m=b)


def _lagged(state: NavState, t_s: float, lag_s: float, pos, vel):
    """The truth at ``t_s - lag_s`` from the history (the newest entry not after it)."""
    h = state.history
    h.append((t_s, pos, vel))
    if lag_s <= 0.0:
        h.popleft() if len(h) > 1 else None
        return pos, vel
    t_want = t_s - lag_s + 1e-9
    while len(h) > 1 and h[1][0] <= t_want:
        h.popleft()
    return h[0][1], h[0][2]


def nav_step(state: NavState, t_s: float, pos_true_m, vel_true_mps, rng: np.random.Generator,
             params: NavParams) -> tuple[np.ndarray, np.ndarray]:
    """The reported (estimated) position [3] m and velocity [3] m/s at ``t_s`` (module docstring).

    Call once per step with non-decreasing ``t_s``; ``pos_true_m`` / ``vel_true_mps`` ENU [3].
    ``state`` is updated in place. Exact params: returns the inputs unchanged.
    """
    if params.exact:
        return pos_true_m, vel_true_mps
    pos = np.asarray(pos_true_m, dtype=np.float64)
    vel = np.asarray(vel_true_mps, dtype=np.float64)
    p_l, v_l = _lagged(state, t_s, params.lag_s, pos, vel)
    due = True
    if params.hz > 0.0:
        t_fix = state.next_fix_n / params.hz
        due = t_s + 1e-9 >= t_fix
        if due:
            state.next_fix_n = int(math.floor(t_s * params.hz + 1e-9)) + 1
    if due:
        dt = t_s - state.fix_t_s if math.isfinite(state.fix_t_s) else 0.0
        if params.walk_mps > 0.0 and dt > 0.0:
            state.walk_m = state.walk_m + params.walk_mps * math.sqrt(dt) * rng.standard_normal(3)
        p = p_l + state.bias_m + state.walk_m
        if params.noise_m > 0.0 or params.noise_alt_m > 0.0:
            p = p + rng.standard_normal(3) * np.array([params.noise_m, params.noise_m, params.noise_alt_m])
        v = v_l + rng.standard_normal(3) * params.vel_noise_mps if params.vel_noise_mps > 0.0 else v_l
        if params.tau_s > 0.0 and state.fix_pos_m is not None and dt > 0.0:
            a = 1.0 - math.exp(-dt / params.tau_s)
            vf = state.fix_vel_mps + a * (v - state.fix_vel_mps)
            pred = state.fix_pos_m + vf * dt
            p, v = pred + a * (p - pred), vf
        state.fix_t_s, state.fix_pos_m, state.fix_vel_mps = float(t_s), p, v
    return state.fix_pos_m + state.fix_vel_mps * (t_s - state.fix_t_s), state.fix_vel_mps


class NavigationModel:
    """One UAV's navigation errors: :func:`nav_init` + :func:`nav_step` with its own generator."""

    def __init__(self, params: NavParams, rng: np.random.Generator) -> None:
        self.params = params
        self.rng = rng
        self.state = nav_init(params, rng)

    def estimate(self, t_s: float, pos_true_m, vel_true_mps) -> tuple[np.ndarray, np.ndarray]:
        return nav_step(self.state, t_s, pos_true_m, vel_true_mps, self.rng, self.params)


class EstimatedFlight:
    """A :class:`sitl.autopilot.FlightModel` whose :meth:`state` reports the ESTIMATED position and
    velocity (the rest of the record, attitude / rates / airspeed, is the inner model's).

    The inner model keeps flying its own (true) state; :meth:`true_state` is the truth (SITL only).
    """

    def __init__(self, inner, model: NavigationModel) -> None:
        self.inner = inner
        self.model = model
        self.dt_s = inner.dt_s
        self._steps = 0
        p = model.params
        self._exact = p.exact
        # between two fixes without lag the estimate is the dead-reckoned last fix: no truth needed, no
        # random draw (nav_step gives the same numbers; this path skips its per-step overhead, issue 15 RTF)
        self._dead_reckon = p.lag_s == 0.0 and p.hz > 0.0
        self._est = self._estimate()

    def __getattr__(self, name):            # sim, sim_state, seed, ... of the inner model
        return getattr(self.inner, name)

    def _estimate(self):
        st = self.inner.state()
        if self._exact:
            return st
        t = self._steps * self.dt_s
        ns, par = self.model.state, self.model.params
        if self._dead_reckon and ns.fix_pos_m is not None and t + 1e-9 < ns.next_fix_n / par.hz:
            p, v = ns.fix_pos_m + ns.fix_vel_mps * (t - ns.fix_t_s), ns.fix_vel_mps
        else:
            p, v = self.model.estimate(t, st.position_enu_m, st.velocity_enu_mps)
        # dataclasses.replace costs ~13 us per physics step; a field copy of the frozen record ~2 us
        est = object.__new__(type(st))
        d = est.__dict__
        d.update(st.__dict__)
        d["position_enu_m"], d["velocity_enu_mps"] = p, v
        return est

    def step(self, target) -> None:
        self.inner.step(target)
        self._steps += 1
        self._est = self._estimate()

    def state(self):
        return self._est

    def true_state(self):
        return self.inner.state()


__all__ = ["EstimatedFlight", "NavParams", "NavState", "NavigationModel", "nav_init", "nav_step",
           "navigation_rng"]
