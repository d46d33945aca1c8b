"""Failsafes of the multi-process mission (issue 8, item 2): the scenario's ``[failsafe]``
table and the pure predictions a process uses when a link goes quiet.

Nothing here imports pymavlink or zenoh. The processes (``companion.companion_proc``,
``companion.muav``) call these functions when a message they expect did not arrive
(``companion.linkfaults`` decides that in lockstep, deterministically):

* :func:`propagate_targets` - the last VFTs (eq. 10-12) carried forward with the leader's
  last known motion (constant speed, turn rate and climb rate: a coordinated turn); the
  formation pattern turns with the leader (``orientation="heading"``) or keeps eq. (10)'s
  ``theta_0 = atan2(y_l, x_l)`` of the propagated leader (``"paper"``);
* :func:`leader_turn_rate` - that turn rate, from two VFT messages;
* :func:`propagate_state` - a UAV's last known state, constant velocity;
* :func:`predict_tracks` - stale obstacle tracks predicted with eq. (17) and its growing
  covariance (``companion.fusion.obstacle.predict_estimate``), so avoidance stays armed.

``[failsafe]`` (all optional; :class:`FailsafeSpec`; issue 13 item 2: these defaults are the one
place the thresholds are stated, and the failsafes run in EVERY mission, with or without ``[links]``,
in realtime and lockstep: docs/faults.md, docs/authority.md):

==============================  =======  ==================================================
``guided_timeout_s``            none     autopilot's GUIDED setpoint timeout (``GUID_TIMEOUT``;
                                         none: the autopilot's default, 3 s as ArduPlane)
``autopilot_timeout_s``         1.0      companion: no message from the autopilot this long (it
                                         streams at 10 Hz; any message is a heartbeat) -> link lost
``retake_interval_s``           1.0      companion: re-send DO_SET_MODE GUIDED at most this often
``muav_timeout_s``              1.5      companion: no VFTs this long -> MUAV lost (hold)
``vft_hold_s``                  15.0     companion: fly propagated VFTs this long, then LOITER
``state_timeout_s``             5.0      MUAV / companions: a UAV's STATE missing this long -> it
                                         leaves the formation (VFTs re-spread)
``obstacle_hold_s``             15.0     companion: keep predicting the last OBSTACLES this long
``setpoint_repeat_s``           none     companion: re-send the cycle's SET_ATTITUDE_TARGET every
                                         this many s within the cycle (lockstep; none: once per
                                         cycle), so one lost frame does not starve the autopilot
==============================  =======  ==================================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any, Mapping

import numpy as np

from companion.fusion.obstacle import predict_estimate
from companion.records import FormationTargets

__all__ = ["FailsafeSpec", "leader_turn_rate", "propagate_targets", "propagate_state", "predict_tracks"]


def _pos_time(where: str, v: Any, *, allow_none: bool = False) -> float | None:
    if v is None and allow_none:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"{where} must be a number, got {v!r}")
    x = float(v)
    if not math.isfinite(x) or x <= 0.0:
        raise ValueError(f"{where} must be finite and > 0, got {v!r}")
    return x


HOLD_REFERENCES: tuple[str, ...] = ("last_motion", "planned")


@dataclass(frozen=True)
class FailsafeSpec:
    """Failsafe timeouts (s); see the module docstring."""

    guided_timeout_s: float | None = None
    autopilot_timeout_s: float = 1.0
    retake_interval_s: float = 1.0
    muav_timeout_s: float = 1.5
    vft_hold_s: float = 15.0
    state_timeout_s: float = 5.0
    obstacle_hold_s: float = 15.0
    setpoint_repeat_s: float | None = None
    #: what held VFTs move with while the MUAV is silent: ``"last_motion"`` (the issue's rule: the
    #: leader's last known speed, turn rate and climb) or ``"planned"`` (the virtual leader's planned
    #: path of the scenario, which every node loads: exact through turns that start during the outage)
    vft_hold_reference: str = "last_motion"
    #: issue 12: retake the autopilot's own guided-timeout fallback after a companion link loss
    #: (``companion.authority``); None: the companion profile's default (sitl true, hardware false)
    retake_after_timeout: bool | None = None

    def __post_init__(self) -> None:
        if self.vft_hold_reference not in HOLD_REFERENCES:
            raise ValueError(f"failsafe.vft_hold_reference must be one of {HOLD_REFERENCES}, "
                             f"got {self.vft_hold_reference!r}")
        for f in fields(self):
            if f.name == "vft_hold_reference":
                continue
            if f.name == "retake_after_timeout":
                if self.retake_after_timeout is not None and not isinstance(self.retake_after_timeout, bool):
                    raise ValueError(f"failsafe.retake_after_timeout must be true or false, "
                                     f"got {self.retake_after_timeout!r}")
                continue
            v = _pos_time(f"failsafe.{f.name}", getattr(self, f.name),
                          allow_none=f.name in ("guided_timeout_s", "setpoint_repeat_s"))
            object.__setattr__(self, f.name, v)
        if self.guided_timeout_s is not None and not 0.1 <= self.guided_timeout_s <= 60.0:
            raise ValueError(f"failsafe.guided_timeout_s must be in [0.1, 60] s (GUID_TIMEOUT), "
                             f"got {self.guided_timeout_s}")
        if self.vft_hold_s < self.muav_timeout_s:
            raise ValueError(f"failsafe.vft_hold_s ({self.vft_hold_s}) must not be below muav_timeout_s "
                             f"({self.muav_timeout_s})")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "failsafe") -> "FailsafeSpec":
        if not isinstance(d, Mapping):
            raise ValueError(f"{where} must be a table, got {d!r}")
        allowed = {f.name for f in fields(cls)}
        unknown = set(d) - allowed
        if unknown:
            raise ValueError(f"{where}: unknown key(s) {sorted(unknown)}; allowed: {sorted(allowed)}")
        return cls(**dict(d))


def _wrap_pi(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def leader_turn_rate(older: FormationTargets, newer: FormationTargets, max_rate_rad_s: float = 0.5) -> float:
    """Turn rate (rad/s, counter-clockwise positive, ENU) of the virtual leader between two VFT
    records: change of ``atan2(v_y, v_x)`` over their time difference, clipped to
    ``+-max_rate_rad_s``; 0 when the times do not increase or the leader is not moving."""
    dt = float(newer.time_s) - float(older.time_s)
    v0 = np.asarray(older.leader_velocity_enu_mps, dtype=np.float64)
    v1 = np.asarray(newer.leader_velocity_enu_mps, dtype=np.float64)
    if not dt > 0.0 or np.hypot(v0[0], v0[1]) < 1e-6 or np.hypot(v1[0], v1[1]) < 1e-6:
        return 0.0
    w = _wrap_pi(math.atan2(v1[1], v1[0]) - math.atan2(v0[1], v0[0])) / dt
    return float(np.clip(w, -max_rate_rad_s, max_rate_rad_s))


def _rot(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s], [s, c]])


def propagate_targets(ft: FormationTargets, time_s: float, turn_rate_rad_s: float = 0.0,
                      orientation: str = "heading") -> FormationTargets:
    """The VFTs ``ft`` (eq. 10-12) carried forward to ``time_s`` with the leader's last motion.

    The leader flies a coordinated turn from ``ft``'s leader state: constant horizontal speed,
    turn rate ``turn_rate_rad_s`` (rad/s, CCW), constant climb rate; its horizontal velocity
    turns by ``d = w tau`` (``tau = time_s - ft.time_s`` s) and its position is
    ``p_l + M(tau) v_h`` with ``M = [[sin d, cos d - 1], [1 - cos d, sin d]] / w`` (``tau I`` for
    ``w -> 0``). The offsets ``u_i - p_l`` (eq. 10-12, altitude offsets included) turn with the
    formation angle ``theta_0`` of ``orientation`` (``heading``: by ``d``; ``paper``: by the
    change of ``atan2(y_l, x_l)``). Shapes as ``ft`` (``[P, 3]`` m ENU); ``reason`` gets
    ``"+held"``. ``tau < 0`` raises ValueError.
    """
    tau = float(time_s) - float(ft.time_s)
    if not math.isfinite(tau) or tau < -1e-9:
        raise ValueError(f"time_s {time_s} is before the VFTs' time {ft.time_s}")
    tau = max(tau, 0.0)
    w = float(turn_rate_rad_s)
    if not math.isfinite(w):
        raise ValueError(f"turn_rate_rad_s must be finite, got {turn_rate_rad_s!r}")
    p0 = np.asarray(ft.leader_position_enu_m, dtype=np.float64)
    v0 = np.asarray(ft.leader_velocity_enu_mps, dtype=np.float64)
    d = w * tau
    if abs(w) < 1e-9:
        m = tau * np.eye(2)
    else:
        m = np.array([[math.sin(d), math.cos(d) - 1.0], [1.0 - math.cos(d), math.sin(d)]]) / w
    p1 = p0.copy()
    p1[:2] = p0[:2] + m @ v0[:2]
    p1[2] = p0[2] + v0[2] * tau
    v1 = v0.copy()
    v1[:2] = _rot(d) @ v0[:2]
    return _move_formation(ft, time_s, p1, v1, orientation, heading_change_rad=d)


def retarget_to_leader(ft: FormationTargets, time_s: float, leader_position_enu_m, leader_velocity_enu_mps,
                       orientation: str = "heading") -> FormationTargets:
    """The VFTs ``ft`` moved rigidly with the leader to a KNOWN leader state at ``time_s`` (the
    virtual leader's planned path: ``failsafe.vft_hold_reference = "planned"``): the offsets
    ``u_i - p_l`` (eq. 10-12, altitude offsets included) turn with the formation angle of
    ``orientation`` (``heading``: the change of the leader's horizontal track; ``paper``: of
    ``atan2(y_l, x_l)``). Positions ``[3]`` m, velocity ``[3]`` m/s, ENU; shapes as ``ft``."""
    p1 = np.asarray(leader_position_enu_m, dtype=np.float64).reshape(3)
    v1 = np.asarray(leader_velocity_enu_mps, dtype=np.float64).reshape(3)
    if not (np.all(np.isfinite(p1)) and np.all(np.isfinite(v1))):
        raise ValueError("retarget_to_leader: leader position and velocity must be finite")
    v0 = np.asarray(ft.leader_velocity_enu_mps, dtype=np.float64)
    d = _wrap_pi(math.atan2(v1[1], v1[0]) - math.atan2(v0[1], v0[0])) if np.hypot(v0[0], v0[1]) > 1e-9 \
        and np.hypot(v1[0], v1[1]) > 1e-9 else 0.0
    return _move_formation(ft, time_s, p1, v1, orientation, heading_change_rad=d)


def _move_formation(ft: FormationTargets, time_s: float, p1: np.ndarray, v1: np.ndarray, orientation: str,
                    heading_change_rad: float) -> FormationTargets:
    """``ft``'s VFTs carried to the leader state ``(p1, v1)`` at ``time_s`` (see the two callers)."""
    p0 = np.asarray(ft.leader_position_enu_m, dtype=np.float64)
    if orientation == "heading":
        dth = heading_change_rad
    elif orientation == "paper":
        dth = _wrap_pi(math.atan2(p1[1], p1[0]) - math.atan2(p0[1], p0[0]))
    else:
        raise ValueError(f"orientation must be 'heading' or 'paper', got {orientation!r}")
    off = np.asarray(ft.targets_enu_m, dtype=np.float64) - p0[None, :]
    r = _rot(dth)
    t1 = np.empty_like(off)
    t1[:, :2] = p1[None, :2] + off[:, :2] @ r.T
    t1[:, 2] = p1[2] + off[:, 2]
    reason = ft.reason if ft.reason.endswith("+held") else f"{ft.reason}+held"
    return replace(ft, time_s=float(time_s), targets_enu_m=t1, leader_position_enu_m=p1,
                   leader_velocity_enu_mps=v1, reason=reason)


def propagate_state(position_enu_m, velocity_enu_mps, dt_s: float) -> np.ndarray:
    """Constant-velocity position ``[3]`` m ENU after ``dt_s`` (>= 0) s."""
    dt = float(dt_s)
    if not math.isfinite(dt) or dt < -1e-9:
        raise ValueError(f"dt_s must be finite and >= 0, got {dt_s!r}")
    return np.asarray(position_enu_m, dtype=np.float64) + np.asarray(velocity_enu_mps, dtype=np.float64) * max(dt, 0.0)


def predict_tracks(tracks, time_s: float, accel_var_m2ps4: float) -> tuple:
    """Tracks (objects with ``.estimate``: :class:`companion.records.ObstacleEstimate`) predicted
    to ``time_s`` with eq. (17) and its process noise (``accel_var_m2ps4``, m^2/s^4): the
    covariance grows, so the avoidance margin (``margin_sigma`` sigma) grows with the age.
    Tracks already at or after ``time_s`` are kept as they are."""

    out = []
    for tr in tracks:
        if tr.estimate.time_s < time_s:
            tr = replace(tr, estimate=predict_estimate(tr.estimate, time_s, accel_var_m2ps4))
        out.append(tr)
    return tuple(out)
