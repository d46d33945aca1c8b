"""``AwpfEnv`` in the ``fixedwing`` dynamics with the disturbances of :mod:`companion.awpf.disturbance`.

:class:`DisturbedAwpfEnv` is :class:`companion.awpf.env.AwpfEnv` (same paths, starts, rewards,
observation layout, 300 m cut) whose dynamics fly in wind and turbulence behind a lagged, delayed
autopilot, and whose OBSERVATION is built from the navigation estimate (position, velocity, the
``e_d`` slot); the reward, ``info["e_d_m"]`` and the following error use the TRUE state. Each
``reset`` draws a new disturbance from the environment's generator after the path and the start,
so one reset seed fixes path, start and disturbance for every follower (held-out evaluation).

Baseline followers get the same estimate: :meth:`DisturbedAwpfEnv.follower_inputs` returns
``(pos, vel, vft_now, vft_ahead, leader_vel)`` as the mission's followers take them
(``companion.pipeline.followers``). The leader path is flown in the air mass (:func:`drifted_path`), as
``fixedwing_wind``'s ``speed_reference = "air"`` leader: with a ground-speed leader a 6 m/s tailwind
would push the slot's airspeed below the band.
"""

from __future__ import annotations

import numpy as np

from companion.awpf import paths as P
from companion.awpf.disturbance import PRESETS, DisturbanceSpec, DisturbedFixedWing
from companion.awpf.env import AwpfEnv
from companion.awpf.observation import OBS_BOUND, OBS_ED, ED_SCALE_M, observation


def disturbance_spec(spec) -> DisturbanceSpec:
    """A :class:`DisturbanceSpec` from a preset name, a dict of its fields, or a spec."""
    if isinstance(spec, DisturbanceSpec):
        return spec
    if isinstance(spec, str):
        if spec not in PRESETS:
            raise ValueError(f"disturbance: unknown preset {spec!r}; expected one of {sorted(PRESETS)}")
        return PRESETS[spec]
    if isinstance(spec, dict):
        return DisturbanceSpec(**{k: tuple(v) if isinstance(v, list) else v for k, v in spec.items()})
    raise ValueError(f"disturbance: expected a preset name, a dict or a DisturbanceSpec, got {spec!r}")


def drifted_path(path: P.LeaderPath, wind_enu_mps: np.ndarray) -> P.LeaderPath:
    """The leader path flown in the AIR MASS (``[leader] speed_reference = "air"`` of ``fixedwing_wind``):
    ``p_g(t) = p_a(t) + w t``, ``v_g(t) = v_a(t) + w`` (``w`` ``[3]`` ENU m/s steady wind); the training path's
    speeds (inside the airspeed band) are then airspeeds, so every slot stays flyable in any wind."""
    w = np.asarray(wind_enu_mps, dtype=np.float64).reshape(1, 3)
    t = np.arange(len(path.pos_enu_m), dtype=np.float64)[:, None] * path.dt_s
    return P.LeaderPath(path.dt_s, path.pos_enu_m + w * t, path.vel_enu_mps + w)


class DisturbedAwpfEnv(AwpfEnv):
    """Single fixed-wing UAV following a VFT in a disturbed world (module doc)."""

    def __init__(self, variant: str = "awpf", spec="fixedwing_wind", episode_s: float | None = None,
                 lookahead_s: float | None = None, headings: str = "any",
                 velocity_reference: str = "leader") -> None:
        super().__init__(variant, "fixedwing", episode_s, lookahead_s=lookahead_s, headings=headings,
                         velocity_reference=velocity_reference)
        self.spec = disturbance_spec(spec)
        self.dyn = DisturbedFixedWing(self.dyn, self.spec, lambda: self.np_random)

    def reset(self, *, seed=None, options=None):
        """As :meth:`AwpfEnv.reset`, then the leader path is carried by the steady wind (see :func:`drifted_path`)."""
        super().reset(seed=seed, options=options)
        self.path = drifted_path(self.path, self.dyn.draw.wind_enu_mps)
        e_d, e_v = self.errors()
        return self._obs(), {"e_d_m": e_d, "e_v_mps": e_v}

    def follower_inputs(self):
        """``(pos [1, 3], vel [1, 3], vft_now [1, 3], vft_ahead [1, 3], leader_vel [3])``: the estimate and targets."""
        pos, vel = self.dyn.est
        return (pos, vel, self._vft(self.t_s)[None], self._vft(self.t_s + self.lookahead_s)[None],
                self.path.velocity(self.t_s))

    def _obs(self) -> np.ndarray:
        pos, vel = self.dyn.measured()
        q_now = self._vft(self.t_s)
        o = observation(pos[0], vel[0], self._vft(self.t_s + self.lookahead_s), self.path.velocity(self.t_s))
        o[OBS_ED] = np.linalg.norm(q_now - pos[0]) / ED_SCALE_M
        return np.clip(o, -OBS_BOUND, OBS_BOUND)

    def step(self, action):
        obs, r, term, trunc, info = super().step(action)
        info["wind_enu_mps"] = self.dyn.wind_now[0].copy()
        return obs, r, term, trunc, info


__all__ = ["DisturbedAwpfEnv", "disturbance_spec", "drifted_path"]
