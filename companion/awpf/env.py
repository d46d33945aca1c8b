"""Gymnasium environments for AWPF training (paper Section IV-A, VI-A).

``AwpfEnv``: one UAV follows one moving VFT. The VFT is the eq. (10)-(12) formation
slot of a randomised smooth virtual-leader path (:mod:`companion.awpf.paths`) with
``beta`` uniform in [0, 2 pi) and ``r_f = 20 m``, so that the one trained policy is the
one every UAV of a 3-, 5- or 8-UAV formation flies (only the VFT allocation changes).

* observation: the paper's 13-vector (:mod:`companion.awpf.observation`), float32, normalised;
* action: the commanded velocity ``[vx, vy, vz]`` ENU m/s in ``[-V, V]^3`` (V = 78 m/s for
  ``paper``; the envelope's max airspeed for ``fixedwing``); its norm is clipped to V;
* reward: ``variant`` in :data:`companion.awpf.rewards.VARIANTS` (single-UAV ones);
* episode: ``episode_s`` seconds, truncated (never terminated); truncated early if ``e_d``
  exceeds ``DIVERGENCE_GUARD_M`` (300 m).

Dynamics:

* ``paper``: 1 s control cycle, the UAV flies the commanded velocity for one cycle
  (speed clipped to [0, 78] m/s), starting at rest near the origin (Section VI-A) in every
  other training episode and near its VFT with the leader's velocity in the others (so the
  following phase is trained from the first episodes); evaluation uses the paper's starts.
* ``fixedwing``: eq. (1)-(9) point mass with the aircraft envelope at 10 Hz (see
  :class:`FixedWingDynamics`), starting airborne at cruise airspeed 30-120 m from the
  leader, or (every other episode) within 15 m of its VFT with the leader's velocity.

``FormationEnv``: FWPF-d-F, all P UAVs in one environment (joint observation ``[13 P]``,
joint action ``[3 P]``), reward :func:`companion.awpf.rewards.reward_fwpf_d_f`.

VFT look-ahead: the VFT slot of the observation is ``u_ie(t + L)``. ``paper`` uses
``L = 0`` (the literal 13-vector: the current VFT); ``fixedwing`` uses ``L = 2 s`` (the MUAV
knows the virtual leader's predetermined path and sends each UAV its target 2 s ahead);
``e_d`` in the observation and in the reward is always eq. (13) at the current time. Why: the
13-vector carries only the norm ``e_v`` of the velocity error, not the leader's velocity
direction, so with the current VFT a linear memoryless law ``v_cmd = v + k e`` gives the
undamped loop ``lambda^2 - (2 - k) lambda + 1 = 0`` (|lambda| = 1; measured 11 <-> 44 m with
k = 1); with a fixed-wing velocity lag tau the lead ``L`` gives a damped loop
(zeta = sqrt(L/tau)/2; a hand law ``(u_ie(t+2) - u)/2`` follows to 0.15-1.2 m). In the
``paper`` setting the learned policies did better WITHOUT the look-ahead (seed 0, 5-UAV
mission: AWPF 3.3 m / FWPF-d-S 1.5 m with L = 0, AWPF 6 m standoff with L = 1 s: there the
deadbeat step exists and AWPF's 0.95 e_v weight makes pure velocity matching nearly as good).

Reset options (evaluation): ``path`` (a LeaderPath), ``beta_rad``, ``start_enu_m``
(``[3]``, or ``[P, 3]`` for the formation env), ``start_vel_enu_mps``.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from companion.awpf import paths as P
from companion.awpf import rewards as R
from companion.awpf.fixedwing import FixedWingDynamics
from companion.constants import DEFAULT_LOOKAHEAD_S as _DEFAULT_LOOKAHEAD_S
from companion.awpf.observation import (  # noqa: F401 (OBS_BOUND re-exported)
    ED_SCALE_M,
    OBS_BOUND,
    OBS_DIM,
    OBS_ED,
    observation,
)

#: Paper Section VI-A: speed limit, m/s, and control cycle, s.
PAPER_MAX_SPEED_MPS: float = 78.0
PAPER_DT_S: float = 1.0
#: First-order velocity lag of the ``paper`` dynamics, s (0: the commanded velocity is reached at once).
PAPER_VELOCITY_LAG_S: float = 0.0
#: Guidance rate of the ``fixedwing`` dynamics (the companion's rate), s.
FIXEDWING_DT_S: float = 0.1
#: Default training episode lengths, s.
DEFAULT_EPISODE_S = {"paper": 100.0, "fixedwing": 60.0}

DYNAMICS: tuple[str, ...] = ("paper", "fixedwing")
#: Divergence guard: an episode is truncated (not terminated: the critic bootstraps, so there is
#: no incentive to diverge) once e_d exceeds this, m. Keeps km-scale random-walk states of the
#: warm-up out of the replay buffer, whose huge targets otherwise dominate the critic's loss.
DIVERGENCE_GUARD_M: float = 300.0
#: Training starts (``paper``): every other episode (odd resets since the last seeded reset) the UAV
#: starts within +-NEAR_START_M of its VFT with the leader's velocity (+2 m/s noise), otherwise at rest
#: near the origin as in Section VI-A. Alternating (not random) keeps the 10-episode moving average of
#: the return, on which convergence is judged, from jumping with the mix of starts.
NEAR_START_M: float = 15.0


class _AlternatingStarts:
    """Mixin: ``_near_start_next()`` alternates far/near starts; a seeded reset restarts the pattern."""

    _resets_since_seed = 0

    def _count_reset(self, seed) -> None:
        if seed is not None:
            self._resets_since_seed = 0
        else:
            self._resets_since_seed += 1

    def _near_start_next(self) -> bool:
        return self._resets_since_seed % 2 == 1
#: Look-ahead of the VFT in the observation (see module doc "VFT look-ahead"), s (in companion.constants).
DEFAULT_LOOKAHEAD_S = _DEFAULT_LOOKAHEAD_S
#: Velocity reference of the reward's e_v: ``leader`` (eq. (14) as printed: the virtual leader's velocity;
#: the default, and always the observation's e_v slot) or ``vft`` (the velocity of the UAV's own VFT slot,
#: which differs from the leader's in turns and while the eq. (10)-(11) bearing turns; with the 0.95 weight
#: of the following phase the printed e_v rewards matching the LEADER's velocity 19x more than holding the
#: slot). An option only: tried for fixedwing, it did not remove the standoff (docs/awpf.md).
VELOCITY_REFERENCES: tuple[str, ...] = ("leader", "vft")
#: Training leader headings: ``any`` (mean track uniform in [-pi, pi), :func:`paths.random_path_any_heading`;
#: the default) or ``outward`` (within +-60 deg of radially outward from a start near [100, 100, 50] m, the
#: first session's distribution, kept for reproducing its figures).
HEADINGS: tuple[str, ...] = ("any", "outward")
#: ``any``-heading far start (paper): at rest, 20-150 m horizontally from the VFT and 0-60 m below it
#: (Section VI-A's geometry: the UAVs start ~130 m from the leader, 50 m below it).
FAR_START_RANGE_M = (20.0, 150.0)
FAR_START_BELOW_M = (0.0, 60.0)


def clip_norm(v: np.ndarray, max_norm: float) -> np.ndarray:
    """Scale rows of ``v [..., 3]`` down so that their norm is <= ``max_norm``."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v * np.minimum(1.0, max_norm / np.maximum(n, 1e-12))


class PaperDynamics:
    """Section VI-A kinematics, dt = 1 s, ``|v_cmd| <= 78 m/s`` (vectorised over UAVs).

    ``tau_s = 0`` (literal): ``v(k+1) = v_cmd``, ``u(k+1) = u(k) + v_cmd dt``.
    ``tau_s > 0``: the velocity follows the command with a first-order lag inside the cycle,
    solved exactly: ``v(t) = v_c + (v_0 - v_c) exp(-t/tau)``,
    ``u(k+1) = u(k) + v_c dt + (v_0 - v_c) tau (1 - exp(-dt/tau))``.
    """

    dt_s = PAPER_DT_S
    max_speed_mps = PAPER_MAX_SPEED_MPS

    def __init__(self, tau_s: float = 0.0) -> None:
        if not np.isfinite(tau_s) or tau_s < 0:
            raise ValueError(f"PaperDynamics: tau_s must be >= 0, got {tau_s}")
        self.tau_s = float(tau_s)
        self.saturations = 0
        self.commands = 0

    def reset(self, pos_enu_m: np.ndarray, vel_enu_mps: np.ndarray) -> None:
        self.pos = np.array(pos_enu_m, dtype=np.float64).reshape(-1, 3)
        self.vel = np.array(vel_enu_mps, dtype=np.float64).reshape(-1, 3)
        self.saturations = 0
        self.commands = 0

    def step(self, v_cmd_enu_mps: np.ndarray) -> None:
        v = np.asarray(v_cmd_enu_mps, dtype=np.float64).reshape(-1, 3)
        self.commands += v.shape[0]
        self.saturations += int(np.sum(np.linalg.norm(v, axis=-1) > self.max_speed_mps + 1e-9))
        vc = clip_norm(v, self.max_speed_mps)
        if self.tau_s == 0.0:
            self.vel = vc
            self.pos = self.pos + vc * self.dt_s
        else:
            decay = np.exp(-self.dt_s / self.tau_s)
            self.pos = self.pos + vc * self.dt_s + (self.vel - vc) * self.tau_s * (1.0 - decay)
            self.vel = vc + (self.vel - vc) * decay


def make_dynamics(name: str, velocity_lag_s: float | None = None):
    """Dynamics object for ``name`` in :data:`DYNAMICS` (``velocity_lag_s``: ``paper`` only, None -> default)."""
    if name == "paper":
        return PaperDynamics(PAPER_VELOCITY_LAG_S if velocity_lag_s is None else velocity_lag_s)
    if name == "fixedwing":
        return FixedWingDynamics()
    raise ValueError(f"unknown dynamics {name!r}; expected one of {DYNAMICS}")


class AwpfEnv(_AlternatingStarts, gym.Env):
    """Single UAV following a moving VFT (see module doc)."""

    metadata = {"render_modes": []}

    def __init__(self, variant: str = "awpf", dynamics: str = "paper", episode_s: float | None = None,
                 formation_radius_m: float = P.FORMATION_RADIUS_M, lookahead_s: float | None = None,
                 max_error_m: float = DIVERGENCE_GUARD_M, velocity_lag_s: float | None = None,
                 headings: str = "any", velocity_reference: str = "leader") -> None:
        self.max_error_m = float(max_error_m)
        if velocity_reference not in VELOCITY_REFERENCES:
            raise ValueError(f"AwpfEnv: velocity_reference must be one of {VELOCITY_REFERENCES}, got {velocity_reference!r}")
        self.velocity_reference = velocity_reference
        if headings not in HEADINGS:
            raise ValueError(f"AwpfEnv: headings must be one of {HEADINGS}, got {headings!r}")
        self.headings = headings
        if variant not in ("awpf", "fwpf-d", "fwpf-dv"):
            raise ValueError(f"AwpfEnv: variant must be awpf, fwpf-d or fwpf-dv, got {variant!r} "
                             "(fwpf-d-f uses FormationEnv)")
        self.variant = variant
        self.dynamics_name = dynamics
        self.dyn = make_dynamics(dynamics, velocity_lag_s)
        self.dt_s = self.dyn.dt_s
        self.episode_s = float(episode_s if episode_s is not None else DEFAULT_EPISODE_S[dynamics])
        if self.episode_s < self.dt_s:
            raise ValueError(f"episode_s must be >= one control cycle ({self.dt_s} s), got {episode_s}")
        self.max_steps = int(round(self.episode_s / self.dt_s))
        self.radius_m = float(formation_radius_m)
        self.lookahead_s = float(lookahead_s if lookahead_s is not None else DEFAULT_LOOKAHEAD_S[dynamics])
        if not np.isfinite(self.lookahead_s) or self.lookahead_s < 0:
            raise ValueError(f"lookahead_s must be >= 0, got {lookahead_s}")
        v = self.dyn.max_speed_mps
        self.action_space = spaces.Box(-v, v, shape=(3,), dtype=np.float32)
        self.observation_space = spaces.Box(-OBS_BOUND, OBS_BOUND, shape=(OBS_DIM,), dtype=np.float32)

    # -- helpers --
    def _vft(self, t_s: float) -> np.ndarray:
        return P.vft_positions(self.path.position(t_s), self.beta, self.radius_m)[0]

    def _obs(self) -> np.ndarray:
        o = observation(self.dyn.pos[0], self.dyn.vel[0], self._vft(self.t_s + self.lookahead_s),
                        self.path.velocity(self.t_s))
        o[OBS_ED] = self.errors()[0] / ED_SCALE_M
        return np.clip(o, -OBS_BOUND, OBS_BOUND)

    def vft_velocity(self, t_s: float) -> np.ndarray:
        """Velocity of the VFT slot ``d u_ie / dt`` at ``t_s`` (central difference over +-0.1 s), ``[3]`` m/s."""
        h = P.GRID_DT_S
        t0, t1 = max(t_s - h, 0.0), min(t_s + h, self.path.duration_s)
        return (self._vft(t1) - self._vft(t0)) / (t1 - t0)

    def errors(self) -> tuple[float, float]:
        """Current ``(e_d, e_v)`` (eq. 13, 14), m and m/s; ``e_v`` against the reward's velocity reference."""
        e_d = float(R.distance_error(self._vft(self.t_s), self.dyn.pos[0]))
        ref = self.path.velocity(self.t_s) if self.velocity_reference == "leader" else self.vft_velocity(self.t_s)
        e_v = float(R.velocity_error(ref, self.dyn.vel[0]))
        return e_d, e_v

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._count_reset(seed)
        options = dict(options or {})
        rng = self.np_random
        dur = self.episode_s + self.lookahead_s + 5.0
        if self.dynamics_name == "paper":
            path = options.get("path")
            if path is None and self.headings == "any":
                path = P.random_path_any_heading(rng, dur)
            elif path is None:
                path = P.random_path(rng, dur, np.array(P.PAPER_LEADER_START_ENU_M) + rng.uniform(-20, 20, 3))
            start = options.get("start_enu_m")
            start_vel = options.get("start_vel_enu_mps", np.zeros(3))
            if start is None:
                if self._near_start_next():
                    # following-phase start: near the VFT, flying roughly with the leader
                    beta = float(options.get("beta_rad", rng.uniform(0, 2 * np.pi)))
                    options["beta_rad"] = beta
                    q0 = P.vft_positions(path.position(0.0), beta, self.radius_m)[0]
                    start = q0 + rng.uniform(-NEAR_START_M, NEAR_START_M, 3)
                    start_vel = path.velocity(0.0) + rng.normal(0.0, 2.0, 3)
                elif self.headings == "any":
                    # Section VI-A-like start at rest, placed relative to the VFT (any heading)
                    beta = float(options.get("beta_rad", rng.uniform(0, 2 * np.pi)))
                    options["beta_rad"] = beta
                    q0 = P.vft_positions(path.position(0.0), beta, self.radius_m)[0]
                    d, az = rng.uniform(*FAR_START_RANGE_M), rng.uniform(-np.pi, np.pi)
                    start = q0 + np.array([d * np.cos(az), d * np.sin(az), -rng.uniform(*FAR_START_BELOW_M)])
                else:
                    # Section VI-A start: at rest near the origin
                    start = np.array([rng.uniform(0, 20), rng.uniform(0, 20), 0.0])
        else:
            options.setdefault("headings", self.headings)
            if "start_enu_m" not in options and self._near_start_next():
                options["near_start"] = True
                options["beta_rad"] = float(options.get("beta_rad", rng.uniform(0, 2 * np.pi)))
            path, start, start_vel = self.dyn.training_start(rng, dur, options)
        self.path = path
        if self.path.duration_s < self.episode_s + self.lookahead_s:
            raise ValueError(f"reset: path lasts {self.path.duration_s} s < episode {self.episode_s} s")
        self.beta = float(options.get("beta_rad", rng.uniform(0, 2 * np.pi)))
        self.t_s = 0.0
        self.k = 0
        self.dyn.reset(np.asarray(start, dtype=np.float64), np.asarray(start_vel, dtype=np.float64))
        e_d, e_v = self.errors()
        return self._obs(), {"e_d_m": e_d, "e_v_mps": e_v}

    def step(self, action):
        a = np.asarray(action, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"AwpfEnv.step: action must be finite, got {a}")
        self.dyn.step(a)
        self.k += 1
        self.t_s = self.k * self.dt_s
        e_d, e_v = self.errors()
        r = float(R.reward(self.variant, e_d, e_v))
        truncated = self.k >= self.max_steps or e_d > self.max_error_m
        info = {"e_d_m": e_d, "e_v_mps": e_v, "speed_mps": float(np.linalg.norm(self.dyn.vel[0])),
                "saturations": self.dyn.saturations, "commands": self.dyn.commands}
        return self._obs(), r, False, truncated, info


class FormationEnv(_AlternatingStarts, gym.Env):
    """FWPF-d-F: the whole formation of ``n_uav`` in one environment (``paper`` dynamics)."""

    metadata = {"render_modes": []}

    def __init__(self, n_uav: int = 5, episode_s: float = DEFAULT_EPISODE_S["paper"],
                 formation_radius_m: float = P.FORMATION_RADIUS_M, velocity_lag_s: float | None = None,
                 headings: str = "any", guard: str = "max") -> None:
        if headings not in HEADINGS:
            raise ValueError(f"FormationEnv: headings must be one of {HEADINGS}, got {headings!r}")
        if guard not in ("max", "mean"):
            raise ValueError(f"FormationEnv: guard must be 'max' (any UAV) or 'mean', got {guard!r}")
        self.headings, self.guard = headings, guard
        if n_uav < 2:
            raise ValueError(f"FormationEnv needs n_uav >= 2, got {n_uav}")
        self.n = int(n_uav)
        self.dyn = make_dynamics("paper", velocity_lag_s)
        self.dt_s = self.dyn.dt_s
        self.episode_s = float(episode_s)
        self.max_steps = int(round(self.episode_s / self.dt_s))
        self.radius_m = float(formation_radius_m)
        self.betas = P.uniform_betas(self.n)
        self.lookahead_s = DEFAULT_LOOKAHEAD_S["paper"]
        self.max_error_m = DIVERGENCE_GUARD_M
        v = self.dyn.max_speed_mps
        self.action_space = spaces.Box(-v, v, shape=(3 * self.n,), dtype=np.float32)
        self.observation_space = spaces.Box(-OBS_BOUND, OBS_BOUND, shape=(OBS_DIM * self.n,), dtype=np.float32)

    def _vfts(self, t_s: float) -> np.ndarray:
        return P.vft_positions(self.path.position(t_s), self.betas, self.radius_m)

    def _obs(self) -> np.ndarray:
        q = self._vfts(self.t_s + self.lookahead_s)
        lv = self.path.velocity(self.t_s)
        e = self.errors()
        o = np.concatenate([observation(self.dyn.pos[i], self.dyn.vel[i], q[i], lv) for i in range(self.n)])
        o[OBS_ED::OBS_DIM] = e / ED_SCALE_M
        return np.clip(o, -OBS_BOUND, OBS_BOUND)

    def errors(self) -> np.ndarray:
        """Per-UAV following errors ``[P]`` (eq. 13), m."""
        return R.distance_error(self._vfts(self.t_s), self.dyn.pos)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._count_reset(seed)
        options = dict(options or {})
        rng = self.np_random
        dur = self.episode_s + self.lookahead_s + 5.0
        self.path = options.get("path")
        if self.path is None and self.headings == "any":
            self.path = P.random_path_any_heading(rng, dur)
        elif self.path is None:
            self.path = P.random_path(rng, dur, np.array(P.PAPER_LEADER_START_ENU_M) + rng.uniform(-20, 20, 3))
        start = options.get("start_enu_m")
        start_vel = np.zeros((self.n, 3))
        if start is None:
            if self._near_start_next():   # same start distribution as AwpfEnv
                start = self._vfts(0.0) + rng.uniform(-NEAR_START_M, NEAR_START_M, (self.n, 3))
                start_vel = self.path.velocity(0.0) + rng.normal(0.0, 2.0, (self.n, 3))
            else:
                base = np.array(formation_starts(self.n))
                start = base + np.concatenate([rng.uniform(-3, 3, (self.n, 2)), np.zeros((self.n, 1))], axis=1)
                if self.headings == "any":
                    # Section VI-A's geometry relative to the leader, rotated by a random angle
                    rel = start - np.array(P.PAPER_LEADER_START_ENU_M)
                    c, s_ = np.cos(a := rng.uniform(-np.pi, np.pi)), np.sin(a)
                    rel[:, :2] = rel[:, :2] @ np.array([[c, s_], [-s_, c]])
                    start = self.path.position(0.0) + rel
        self.t_s = 0.0
        self.k = 0
        self.dyn.reset(np.asarray(start), start_vel)
        return self._obs(), {"e_d_m": self.errors()}

    def step(self, action):
        a = np.asarray(action, dtype=np.float64).reshape(self.n, 3)
        if not np.all(np.isfinite(a)):
            raise ValueError("FormationEnv.step: action must be finite")
        self.dyn.step(a)
        self.k += 1
        self.t_s = self.k * self.dt_s
        e = self.errors()
        r = R.reward_fwpf_d_f(e, self.dyn.pos, self._vfts(self.t_s))
        info = {"e_d_m": e, "speed_mps": np.linalg.norm(self.dyn.vel, axis=-1)}
        # guard per UAV (``max``, default: any UAV past 300 m cuts the episode; a shared per-UAV actor keeps
        # the untrained formation together) or on the MEAN error (``mean``, the first session's choice for
        # its joint 65 -> 15 actor, of which one of 5 UAVs passed 300 m within 2-3 steps)
        worst = np.max(e) if self.guard == "max" else np.mean(e)
        return self._obs(), float(r), False, bool(self.k >= self.max_steps or worst > self.max_error_m), info


def formation_starts(n_uav: int) -> list[tuple[float, float, float]]:
    """Start positions (ENU m) of ``n_uav`` UAVs: Section VI-A's five, then more on the same 5 m grid."""
    extra = [(0.0, 0.0, 0.0), (20.0, 20.0, 0.0), (0.0, 10.0, 0.0), (10.0, 0.0, 0.0), (20.0, 10.0, 0.0),
             (10.0, 20.0, 0.0)]
    allp = list(P.PAPER_UAV_STARTS_ENU_M) + extra
    if n_uav > len(allp):
        raise ValueError(f"formation_starts: at most {len(allp)} UAVs, got {n_uav}")
    return allp[:n_uav]


def make_env(variant: str, dynamics: str = "paper", episode_s: float | None = None,
             lookahead_s: float | None = None, velocity_lag_s: float | None = None,
             headings: str = "any", formation_guard: str = "max", velocity_reference: str = "leader") -> gym.Env:
    """The training environment of ``variant`` (``fwpf-d-f`` -> FormationEnv of 5 UAVs, paper dynamics)."""
    if variant == "fwpf-d-f":
        if dynamics != "paper":
            raise ValueError("fwpf-d-f is only defined for the paper dynamics")
        env = FormationEnv(5, episode_s if episode_s is not None else DEFAULT_EPISODE_S["paper"],
                           velocity_lag_s=velocity_lag_s, headings=headings, guard=formation_guard)
        if lookahead_s is not None:
            env.lookahead_s = float(lookahead_s)
        return env
    return AwpfEnv(variant, dynamics, episode_s, lookahead_s=lookahead_s, velocity_lag_s=velocity_lag_s,
                   headings=headings, velocity_reference=velocity_reference)
