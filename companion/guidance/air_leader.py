"""The virtual leader flown in the air mass (issue 15, ``[leader] speed_reference = "air"``).

With ``speed_reference = "ground"`` (the default) each segment's ``speed_mps`` is the leader's
GROUND speed and the path is integrated once, before the mission
(:meth:`companion.scenario.LeaderSpec.path`). With ``"air"`` it is the leader's AIRSPEED ``V_a``:
the ground track still turns at the segment's turn rate, but the along-track ground speed is the
wind-triangle solution

    v_g(chi) = w . t + sqrt(V_a^2 - |w x t|^2),     t = (cos chi, sin chi)          (m/s)

(``w`` the horizontal wind, ENU m/s; ``chi`` the ground track, rad from east, CCW; ``|w x t|``
the crosswind component; the aircraft crabs into it). ``w`` is the FORMATION's air-data wind
estimate (:class:`companion.guidance.wind.FormationWind`), never the world's wind, so the path
cannot be known before the flight: it is an integrated state, :class:`AirLeaderPath`, advanced by
both the MUAV process and the in-process runner with :func:`air_leader_step` (the one pure
function), once per cycle with that cycle's estimate. Queries ahead of the integrated time (the
follower's ``u_ie(t + L)``, VFEO's ``t + period``) propagate the state with the latest estimate
(constant wind over the look-ahead).

In calm air (estimate gated to exactly zero) ``v_g = sqrt(V_a^2) = V_a``: the same numbers as the
ground path. A crosswind at or above the airspeed (``|w x t| >= V_a``) has no solution: the
square root is taken of ``max(., 0)`` (the leader drifts with the wind, stated; far outside any
scenario: 6 m/s wind against 25 m/s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from companion.awpf.paths import LeaderPath, arc_displacement_m


def wind_triangle_ground_speed_mps(airspeed_mps: float, track_rad: float, wind_enu_mps) -> float:
    """``v_g = w.t + sqrt(V_a^2 - |w x t|^2)`` (module docstring), m/s; ``wind_enu_mps`` [2] or [3]
    (the vertical part is ignored), ``track_rad`` the ground track (rad from east, CCW)."""
    c, s = math.cos(track_rad), math.sin(track_rad)
    wx, wy = float(wind_enu_mps[0]), float(wind_enu_mps[1])
    along = wx * c + wy * s
    cross = wx * s - wy * c
    return along + math.sqrt(max(airspeed_mps * airspeed_mps - cross * cross, 0.0))


@dataclass(frozen=True)
class AirLeaderState:
    """The integrated leader at grid index ``k`` (time ``k dt_s``): ENU position m, ground track rad."""

    k: int
    pos_enu_m: tuple[float, float, float]
    track_rad: float


def _segment_index(ends: np.ndarray, t_s: float) -> int:
    return min(int(np.searchsorted(ends, t_s, side="right")), len(ends) - 1)


@lru_cache(maxsize=64)
def _segment_times(durations_s: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """``(starts, ends)`` s of segments with these durations (read-only; cached: every grid step asks)."""
    ends = np.cumsum(durations_s)
    starts = ends - np.array(durations_s)
    ends.flags.writeable = starts.flags.writeable = False
    return starts, ends


def air_leader_velocity(spec, state: AirLeaderState, dt_s: float, wind_enu_mps) -> np.ndarray:
    """Ground velocity ``[3]`` ENU m/s of the leader at ``state`` in wind ``wind_enu_mps``."""
    segs = spec.segments
    _, ends = _segment_times(tuple(g.duration_s for g in segs))
    t = state.k * dt_s
    j = _segment_index(ends, t)
    g = segs[j]
    vg = wind_triangle_ground_speed_mps(g.speed_at(t - (ends[j] - g.duration_s)), state.track_rad, wind_enu_mps)
    return np.array([vg * math.cos(state.track_rad), vg * math.sin(state.track_rad), g.climb_rate_mps])


def air_leader_step(spec, state: AirLeaderState, dt_s: float, wind_enu_mps) -> AirLeaderState:
    """One grid step ``dt_s`` of the air-mass leader of ``spec`` (a :class:`~companion.scenario.LeaderSpec`)
    in the constant wind ``wind_enu_mps``, split at segment boundaries as the ground path is; each piece
    an exact circular arc at the piece's mean ground speed (airspeed at the piece's mean, wind triangle
    at its mid track). Zero wind: the ground path's own arithmetic (identical numbers)."""
    segs = spec.segments
    starts, ends = _segment_times(tuple(g.duration_s for g in segs))
    last = len(segs) - 1
    t0 = state.k * dt_s
    a = t0
    j = _segment_index(ends, t0)
    p = np.array(state.pos_enu_m, dtype=np.float64)
    chi = float(state.track_rad)
    calm = float(wind_enu_mps[0]) == 0.0 and float(wind_enu_mps[1]) == 0.0
    while a < t0 + dt_s - 1e-12:
        g = segs[j]
        b = t0 + dt_s if j == last else min(t0 + dt_s, float(ends[j]))
        h = b - a
        va = 0.5 * (g.speed_at(a - starts[j]) + g.speed_at(b - starts[j]))
        w = g.turn_rate_rad_s
        vm = va if calm else wind_triangle_ground_speed_mps(va, chi + 0.5 * w * h, wind_enu_mps)
        dx, dy = arc_displacement_m(vm, chi, w, h)
        p = p + np.array([dx, dy, g.climb_rate_mps * h])
        chi += w * h
        a = b
        j = min(j + 1, last)
    return AirLeaderState(state.k + 1, (float(p[0]), float(p[1]), float(p[2])), chi)


class AirLeaderPath:
    """The air-mass leader as an integrated state with the :class:`~companion.awpf.paths.LeaderPath`
    interface (``position(t)`` / ``velocity(t)``, ENU m and m/s, linear interpolation on the ``dt_s`` grid).

    :meth:`advance` integrates the grid up to ``t_s`` with the wind estimate of that cycle and keeps the
    history (the record and the metrics read it); a query beyond the integrated time propagates the
    last state with the latest estimate (not stored; recomputed after each :meth:`advance`)."""

    def __init__(self, spec, duration_s: float, dt_s: float = 0.1) -> None:
        self.spec = spec
        self.dt_s = float(dt_s)
        self._n = int(round(duration_s / dt_s)) + 1          # grid points, as LeaderPath
        self.duration_s = (self._n - 1) * self.dt_s
        s0 = AirLeaderState(0, tuple(float(x) for x in spec.start_enu_m), float(spec.track_rad))
        self.wind_enu_mps = np.zeros(3)
        self._states = [s0]
        self._vel = [air_leader_velocity(spec, s0, self.dt_s, self.wind_enu_mps)]
        self._future: list[AirLeaderState] = []
        self._future_vel: list[np.ndarray] = []

    @property
    def integrated_s(self) -> float:
        return self._states[-1].k * self.dt_s

    def advance(self, t_s: float, wind_enu_mps) -> None:
        """Integrate the grid to the last point at or before ``t_s`` with ``wind_enu_mps`` (ENU m/s) and
        make it the wind of the look-ahead queries."""
        w = np.asarray(wind_enu_mps, dtype=np.float64).copy()
        self.wind_enu_mps = w
        n = int(math.floor(t_s / self.dt_s + 1e-9))
        while self._states[-1].k < n:
            s = air_leader_step(self.spec, self._states[-1], self.dt_s, w)
            self._states.append(s)
            self._vel.append(air_leader_velocity(self.spec, s, self.dt_s, w))
        self._future, self._future_vel = [], []

    def _at(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        n = len(self._states)
        if i < n:
            return np.array(self._states[i].pos_enu_m), self._vel[i]
        while n + len(self._future) <= i:
            prev = self._future[-1] if self._future else self._states[-1]
            s = air_leader_step(self.spec, prev, self.dt_s, self.wind_enu_mps)
            self._future.append(s)
            self._future_vel.append(air_leader_velocity(self.spec, s, self.dt_s, self.wind_enu_mps))
        f = i - n
        return np.array(self._future[f].pos_enu_m), self._future_vel[f]

    def _index(self, t_s: float) -> tuple[int, float]:
        # LeaderPath's own arithmetic (same grid size and interpolation: calm air gives its numbers)
        if not np.isfinite(t_s) or t_s < 0 or t_s > self.duration_s + 1e-9:
            raise ValueError(f"AirLeaderPath: t_s={t_s} outside [0, {self.duration_s}] s")
        f = t_s / self.dt_s
        i = min(int(np.floor(f + 1e-9)), self._n - 2)
        return i, f - i

    def position(self, t_s: float) -> np.ndarray:
        """Leader position at ``t_s``, ``[3]`` ENU m."""
        i, a = self._index(t_s)
        return (1 - a) * self._at(i)[0] + a * self._at(i + 1)[0]

    def velocity(self, t_s: float) -> np.ndarray:
        """Leader ground velocity at ``t_s``, ``[3]`` ENU m/s."""
        i, a = self._index(t_s)
        return (1 - a) * self._at(i)[1] + a * self._at(i + 1)[1]

    def as_leader_path(self) -> LeaderPath:
        """The integrated history as a :class:`LeaderPath` (for the record)."""
        return LeaderPath(dt_s=self.dt_s, pos_enu_m=np.array([s.pos_enu_m for s in self._states]),
                          vel_enu_mps=np.array(self._vel))


def advance_leader(path, formation_wind, t_s: float, air_states) -> None:
    """The one per-cycle call that moves the air-mass leader (the MUAV process, the in-process runner
    and the replay all call it): ``formation_wind.update_states(t_s, air_states)``
    (:class:`companion.guidance.wind.FormationWind`; ``air_states`` an iterable of
    ``(v_ground_enu_mps [3], airspeed_mps, yaw_ned_rad)``, one per UAV of the cycle's STATEs) and
    :meth:`AirLeaderPath.advance` to ``t_s`` with that estimate. A ground path (not an
    :class:`AirLeaderPath`) is left alone and the estimate is not updated."""
    if isinstance(path, AirLeaderPath):
        path.advance(t_s, formation_wind.update_states(t_s, air_states))


def air_leader_hold(spec, time_s: float, leader_pos_enu_m, leader_vel_enu_mps, until_s: float, wind_enu_mps,
                    dt_s: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """The air-mass leader carried from a KNOWN state to ``until_s`` (a companion's
    ``failsafe.vft_hold_reference = "planned"`` hold in a ``speed_reference = "air"`` mission).

    The state is the last one the MUAV sent (a VFTS message's ``leader_position_enu_m`` [3] m and
    ``leader_velocity_enu_mps`` [3] m/s, ENU, at ``time_s``, a point of the ``dt_s`` grid within 1e-6 s,
    else ValueError): grid index ``round(time_s / dt_s)``, the ground track ``atan2(v_n, v_e)``; then
    :func:`air_leader_step` in the constant wind ``wind_enu_mps`` (the holder's own air-data estimate,
    never the world's) and :class:`AirLeaderPath`'s linear interpolation. Returns ``(position [3] m,
    velocity [3] m/s)`` at ``until_s >= time_s``. Anchored on the MUAV's own state at the same grid
    point with the MUAV's wind, it gives the MUAV's numbers (tested)."""
    k0 = int(round(time_s / dt_s))
    if abs(k0 * dt_s - time_s) > 1e-6 or until_s < time_s - 1e-9:
        raise ValueError(f"air_leader_hold: time_s={time_s} must lie on the {dt_s} s grid and <= until_s={until_s}")
    p0 = np.asarray(leader_pos_enu_m, dtype=np.float64).reshape(3)
    v0 = np.asarray(leader_vel_enu_mps, dtype=np.float64).reshape(3)
    w = np.asarray(wind_enu_mps, dtype=np.float64)
    s = AirLeaderState(k0, (float(p0[0]), float(p0[1]), float(p0[2])), math.atan2(v0[1], v0[0]))
    f = until_s / dt_s
    i = max(int(np.floor(f + 1e-9)), k0)
    a = f - i
    while s.k < i:
        s = air_leader_step(spec, s, dt_s, w)
    p_i = np.array(s.pos_enu_m) if s.k > k0 else p0
    v_i = air_leader_velocity(spec, s, dt_s, w) if s.k > k0 else v0
    if a <= 1e-9:
        return p_i, v_i
    s1 = air_leader_step(spec, s, dt_s, w)
    return (1 - a) * p_i + a * np.array(s1.pos_enu_m), (1 - a) * v_i + a * air_leader_velocity(spec, s1, dt_s, w)


def leader_path_for(spec, duration_s: float, dt_s: float = 0.1):
    """The leader path object of ``spec``: the precomputed ground path (``speed_reference = "ground"``)
    or an :class:`AirLeaderPath` to :meth:`~AirLeaderPath.advance` each cycle (``"air"``)."""
    if spec.speed_reference == "air":
        return AirLeaderPath(spec, duration_s, dt_s)
    return spec.path(duration_s, dt_s)


__all__ = ["AirLeaderPath", "AirLeaderState", "advance_leader", "air_leader_hold", "air_leader_step",
           "air_leader_velocity", "leader_path_for",
           "wind_triangle_ground_speed_mps"]
