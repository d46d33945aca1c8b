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

Formation-correlated errors (``gps_common_fraction`` = f in [0, 1], issue 15): receivers tens of
metres apart tracking the same satellites share most of their error (ionosphere, troposphere,
ephemeris, satellite clock); what differs is multipath and receiver noise. Each error term (bias,
walk, white position noise, velocity noise) is the sum of a per-UAV part with ``(1 - f)`` of its
variance and a COMMON part with ``f`` of it, so that a UAV's total 1-sigma is unchanged and two UAVs'
errors have correlation ``f`` (their difference has ``2 (1 - f)`` of one variance). The common part
(:class:`CommonNavError`) lives on the fix grid ``t_n = n / gps_hz``: fix ``n`` draws from
``companion.seeds.stream(mission_seed, "navigation-common", n + 1)`` (index 0: the bias), its walk
steps ``gps_walk_mps sqrt(1 / gps_hz)`` per grid step; every autopilot process computes the same
numbers from the mission seed alone. f = 0: no common draw, the per-UAV draws and numbers as before.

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
    common_fraction: float = 0.0        #: f: share of each error variance common to the formation

    @classmethod
    def from_environment(cls, env: EnvironmentSpec) -> "NavParams":
        return cls(env.gps_noise_m, env.vertical_noise_m, env.gps_walk_mps, env.gps_bias_m, env.gps_drift_alt_m,
                   env.gps_vel_noise_mps, env.gps_lag_ms / 1000.0, env.gps_hz, env.nav_filter_tau_s,
                   env.gps_common_fraction)

    @property
    def exact(self) -> bool:
        return all(getattr(self, f.name) == 0.0 for f in dataclasses.fields(self) if f.name != "common_fraction")

    def scaled(self, fraction: float) -> "NavParams":
        """The error amplitudes times ``sqrt(fraction)`` (variance times ``fraction``); timing unchanged.
        ``fraction = 1``: the very same numbers (``x * 1.0``)."""
        k = math.sqrt(fraction)
        return dataclasses.replace(self, noise_m=self.noise_m * k, noise_alt_m=self.noise_alt_m * k,
                                   walk_mps=self.walk_mps * k, bias_m=self.bias_m * k,
                                   drift_alt_m=self.drift_alt_m * k, vel_noise_mps=self.vel_noise_mps * k)


class CommonNavError:
    """The formation's common GNSS error (module docstring): ``at(n)`` -> ``(position [3] m, velocity
    [3] m/s)`` of fix ``n``, identical in every process for the same ``mission_seed``. ``params``: the
    COMMON amplitudes (:meth:`NavParams.scaled` by f); ``hz`` > 0. Sequential in ``n`` (a skipped fix
    index is drawn anyway, so the walk does not depend on the caller's step)."""

    def __init__(self, params: NavParams, mission_seed: int) -> None:
        if not params.hz > 0.0:
            raise ValueError("CommonNavError: needs a fix rate gps_hz > 0")
        self.p = params
        self.seed = int(mission_seed) & 0x7FFFFFFF
        g = seeds.stream(self.seed, "navigation-common", 0)
        self.bias_m = g.standard_normal(3) * np.array([params.bias_m, params.bias_m, params.drift_alt_m])
        self.walk_m = np.zeros(3)
        self._n = -1
        self._last = (self.bias_m.copy(), np.zeros(3))

    def at(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        p = self.p
        if n < self._n:
            raise ValueError(f"CommonNavError: fix {n} before fix {self._n}")
        while self._n < n:
            self._n += 1
            step, noise, vn = common_fix_draws(self.seed, self._n)
            if self._n > 0 and p.walk_mps > 0.0:
                self.walk_m = self.walk_m + p.walk_mps * math.sqrt(1.0 / p.hz) * step
            pos = self.bias_m + self.walk_m + noise * np.array([p.noise_m, p.noise_m, p.noise_alt_m])
            self._last = (pos, vn * p.vel_noise_mps)
        return self._last


_COMMON_TAG: int = seeds.TAGS["navigation-common"]


def common_fix_draws(mission_seed: int, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The three standard-normal [3] draws (walk step, position noise, velocity noise) of common fix
    ``n``: ``seeds.stream(mission_seed, "navigation-common", n + 1)``'s first 9 normals, the same numbers
    (unit-tested), built as ``Generator(PCG64(SeedSequence(...)))`` directly and drawn at once
    (about half the cost of ``default_rng`` + three draws; once per fix in every autopilot, issue 15 RTF)."""
    z = np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(mission_seed), _COMMON_TAG, int(n) + 1]))
                            ).standard_normal(9)
    return z[0:3], z[3:6], z[6:9]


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
    common: CommonNavError | None = None            #: the formation's common error (f > 0)


def navigation_rng(uav_seed: int) -> np.random.Generator:
    """The navigation-error stream of one autopilot (``uav_seed``: its ``--seed``, i.e.
    ``seeds.child_seed(scenario seed, "sitl", uav_id)``, as the launcher passes it)."""
    return seeds.stream(int(uav_seed) & 0x7FFFFFFF, "navigation")


def nav_init(params: NavParams, rng: np.random.Generator) -> NavState:
    """Initial state: the constant bias drawn (no draw when both bias terms are 0). ``params``: the
    PER-UAV amplitudes (:func:`split_params`)."""
    if params.bias_m > 0.0 or params.drift_alt_m > 0.0:
        b = rng.standard_normal(3) * np.array([params.bias_m, params.bias_m, params.drift_alt_m])
    else:
        b = np.zeros(3)
    return NavState(bias_m=b)


def split_params(params: NavParams) -> tuple[NavParams, NavParams | None]:
    """``(per-UAV, common)`` amplitudes: variance ``(1 - f)`` and ``f`` of each term (f = 0: the
    params themselves and None)."""
    f = params.common_fraction
    if f <= 0.0:
        return params, None
    return params.scaled(1.0 - f), params.scaled(f)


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
        if state.common is not None:      # the formation's common error of this fix (grid index)
            cp, cv = state.common.at(int(math.floor(t_s * params.hz + 1e-9)))
            p, v = p + cp, v + cv
        if params.tau_s > 0.0 and state.fix_pos_m is not None and dt > 0.0:
            a = 1.0 - math.exp(-dt / params.tau_s)
            vf = state.fix_vel_mps + a * (v - state.fix_vel_mps)
            pred = state.fix_pos_m + vf * dt
            p, v = pred + a * (p - pred), vf
        state.fix_t_s, state.fix_pos_m, state.fix_vel_mps = float(t_s), p, v
    return state.fix_pos_m + state.fix_vel_mps * (t_s - state.fix_t_s), state.fix_vel_mps


class NavigationModel:
    """One UAV's navigation errors: :func:`nav_init` + :func:`nav_step` with its own generator."""

    def __init__(self, params: NavParams, rng: np.random.Generator, mission_seed: int | None = None) -> None:
        own, common = split_params(params)
        if common is not None and mission_seed is None:
            raise ValueError("environment.gps_common_fraction: the common GNSS error needs the mission seed "
                             "(autopilot --mission-seed)")
        self.params = own
        self.rng = rng
        self.state = nav_init(own, rng)
        if common is not None:
            self.state.common = CommonNavError(common, int(mission_seed))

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
        #: the last fix as floats: (fix_pos_m array, x, y, z, vx, vy, vz, time of the next fix, fix time)
        self._fix_floats: tuple | None = None
        self._est = self._estimate()

    def __getattr__(self, name):            # sim, sim_state, seed, ... of the inner model
        return getattr(self.inner, name)

    def _estimate(self):
        st = self.inner.state()
        if self._exact:
            return st
        t = self._steps * self.dt_s
        ns, par = self.model.state, self.model.params
        ff = self._fix_floats
        if self._dead_reckon and ns.fix_pos_m is not None and (ff is None or ff[0] is not ns.fix_pos_m):
            # a new fix (nav_step sets fix_pos_m, fix_vel_mps and next_fix_n together): its numbers as floats
            ff = self._fix_floats = (ns.fix_pos_m, *ns.fix_pos_m.tolist(), *ns.fix_vel_mps.tolist(),
                                     ns.next_fix_n / par.hz, ns.fix_t_s)
        if ff is not None and ff[0] is ns.fix_pos_m and t + 1e-9 < ff[7]:
            # p_n + v_n (t - t_n) per component in Python floats: the same IEEE operations as the numpy
            # expression (bitwise equal, unit-tested), 3-4x cheaper on [3] arrays (issue 15 RTF)
            dt = t - ff[8]
            p = np.array([ff[1] + ff[4] * dt, ff[2] + ff[5] * dt, ff[3] + ff[6] * dt])
            v = ns.fix_vel_mps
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


__all__ = ["CommonNavError", "EstimatedFlight", "common_fix_draws", "NavParams", "split_params", "NavState", "NavigationModel", "nav_init", "nav_step",
           "navigation_rng"]
