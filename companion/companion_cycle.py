"""The companion's per-cycle pieces, a mixin of :class:`companion.companion_proc.Companion`
(split out of it unchanged): STATE(k) from the telemetry (:meth:`CompanionCycle.nav_state`), the
sensing stage (``sense``), the whole formation's guidance (``command``) and the eq. (7)-(9)
velocity loop -> setpoint (``actuate``); plus the released-UAV obstacle tracks (issue 12) and the
SITL truth key (issue 8).
"""

from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np

from companion import events as ev
from companion.companion_setup import nav_fix
from companion.mesh import codec
from companion.pipeline.guide import guide
from companion.pipeline.track_labelfree import detect_list, empty_list
from companion.pipeline.sense import sense
from companion.pipeline.types import PlanResult, Track
from companion.records import ObstacleEstimate, UavState
from companion.sim_truth import sim_state_fix

log = logging.getLogger("companion")


class CompanionCycle:
    """Per-cycle stages of one companion (a mixin: the process owns the state)."""

    def nav_state(self, k: int, t: float, last: dict | None = None) -> codec.StateMsg:
        """STATE(k) in the mission ENU frame (``companion_setup.nav_fix``: GLOBAL_POSITION_INT about
        the scenario origin, or LOCAL_POSITION_NED when the EKF origin is the mission origin),
        extrapolated to t_k in lockstep; carries this companion's authority state."""
        last = self.link.last if last is None else last
        fix = nav_fix(last, self.origin, self.link.gps_origin)
        att = last.get("ATTITUDE")
        hud = last.get("VFR_HUD")
        if fix is None or att is None:
            raise RuntimeError(f"UAV {self.uid}: no position ({nav_fix.__name__}) / ATTITUDE from the autopilot yet")
        pos, vel, boot_s, src = fix
        if src != self._pos_source:
            self.events.append(ev.PositionSource(t, self.uid, src).as_dict())
            log.info("uav %d: position from %s", self.uid, src)
            self._pos_source = src
        pos = pos + vel * (t - boot_s) if self.args.clock == "lockstep" else pos
        auth = self._auth_out.state.value if self._auth_out is not None else "standby"
        return codec.StateMsg(self.uid, k, t, pos, vel, float(att.roll), float(att.pitch), float(att.yaw),
                              float(hud.airspeed) if hud is not None else float(np.linalg.norm(vel)),
                              authority=auth)

    def truth_state(self, k: int, t: float) -> codec.StateMsg:
        """SITL only: STATE(k) of the truth for the world (``uav/<id>/truth``): the unimpaired telemetry
        (issue 8), its position and velocity replaced by the autopilot's SIM_STATE when the scenario
        has navigation errors (issue 15; extrapolated to t_k in lockstep like :meth:`nav_state`)."""
        st = self.nav_state(k, t, self.link.truth_last)
        sim = self.link.truth_last.get("SIM_STATE") if self._sim_truth else None
        if sim is None:
            return st
        pos, vel = sim_state_fix(sim, self.origin)
        if self.args.clock == "lockstep":
            fix = nav_fix(self.link.truth_last, self.origin, self.link.gps_origin)
            pos = pos + vel * (t - fix[2])      # SIM_STATE is sent in the same tick as the position fix
        return replace(st, position_enu_m=pos, velocity_enu_mps=vel)

    def sense(self, k: int, t: float, me: codec.StateMsg, echo: codec.EchoMsg | None
              ) -> codec.ReportsMsg | codec.DetectionsMsg:
        """Stage 1 of the pipeline on this UAV's echo (:func:`companion.pipeline.sense.sense`); with
        ``[sensing] labels = "label-free"`` the unlabelled detection list (:meth:`sense_labelfree`)."""
        if self.scn.sensing.labels == "label-free":
            return self.sense_labelfree(k, t, me, echo)
        if echo is None or echo.channels.shape[0] == 0:
            return codec.ReportsMsg(self.uid, k, t)
        st = UavState(uav_id=self.uid, time_s=t, position_enu_m=me.position_enu_m, velocity_enu_mps=me.velocity_enu_mps)
        labels, reps = sense(echo.channels, echo.obstacle_indices, self.config, self.scn.sensing, st)
        return codec.ReportsMsg(self.uid, k, t, labels, reps)

    def sense_labelfree(self, k: int, t: float, me: codec.StateMsg, echo: codec.EchoMsg | None
                        ) -> codec.DetectionsMsg:
        """Issue 14: CFAR detection on this UAV's scene channel
        (:func:`companion.pipeline.track_labelfree.detect_list`, the in-process runner's call), tagged
        with its own STATE(k); an empty list (still carrying the state) when no scene echo came."""
        if echo is None or not echo.scene or echo.channels.shape[0] != 1:
            d = empty_list(self.uid, t, me.position_enu_m, me.velocity_enu_mps)
        else:
            d = detect_list(echo.channels, self.config, self.scn.sensing.convention, self.uid, t,
                            me.position_enu_m, me.velocity_enu_mps)
        return codec.DetectionsMsg(self.uid, k, t, d)

    def command(self, t: float, states: dict, vfts: dict, obstacles: codec.ObstaclesMsg | None):
        """Own velocity command ``[3]`` from the whole formation's guidance (the pipeline's pure calls)."""
        now, ahead = vfts[0].targets, vfts[1].targets
        ids = [u for u in now.uav_ids if u in states and u in ahead.uav_ids]
        if self.uid not in ids:         # not in the MUAV's formation (e.g. dropped after lost reports)
            return None
        rows_now = [now.uav_ids.index(u) for u in ids]
        rows_ahead = [ahead.uav_ids.index(u) for u in ids]
        pos = np.array([states[u].position_enu_m for u in ids])
        vel = np.array([states[u].velocity_enu_mps for u in ids])
        v3 = self.follower(pos, vel, now.targets_enu_m[rows_now], ahead.targets_enu_m[rows_ahead],
                           now.leader_velocity_enu_mps)
        plan = None
        p = self.plan
        fresh = t - self._plan_t < self.scn.sensing.period_s - 1e-9     # a lost PLAN does not linger
        if p is not None and fresh and p.vfeo_triggered and tuple(p.targets.uav_ids) == tuple(ids):
            plan = PlanResult(p.targets, p.targets, p.predicted_eps_p_m, True, p.vfeo_eps_p_m, -1)
        tracks = tuple(Track(tr.index, tr.estimate, tr.last_fix_s) for tr in (obstacles.tracks if obstacles else ()))
        tracks += released_tracks(t, states, ids)
        g = guide(self.scn, pos, vel, v3, plan, tracks, self.scn.dt_s, t)
        i = ids.index(self.uid)
        return g.v_cmd_enu_mps[i], bool(g.avoid_active[i])

    def actuate(self, k: int, t: float, me: codec.StateMsg, v_cmd: np.ndarray, avoid: bool,
                send: bool = True) -> None:
        """Eq. (7)-(9) velocity loop -> setpoint; sent only if ``send`` (the authority's may_command /
        PX4 pre-stream), else the link stops repeating the last one (issue 12). Recorded either way
        (``sent``)."""
        # the aircraft is a fixed wing whatever dynamics the follower was trained for: always the
        # fixed-wing velocity loop (a kinematic (v_cmd - v)/dt would saturate every setpoint)
        accel, sp = self.actuator.update(t, me.position_enu_m, me.velocity_enu_mps, me.yaw_rad, v_cmd,
                                         me.airspeed_mps)
        if send:
            if self._repeater is not None:
                with self._repeater.lock:
                    self.link.send_setpoint(sp, t)
            else:
                self.link.send_setpoint(sp, t)
            self._last_sp_t = t
            self.n_setpoints += 1
        else:
            self.link.stop_setpoints()
        self.rows["setpoint_sent"].append(bool(send))
        if avoid != self._avoid:
            self.events.append((ev.AvoidStart if avoid else ev.AvoidEnd)(t, self.uid).as_dict())
            self._avoid = avoid
        for name, v in (("time_s", t), ("pos_enu_m", me.position_enu_m), ("vel_enu_mps", me.velocity_enu_mps),
                        ("v_cmd_enu_mps", v_cmd), ("accel_cmd_enu_mps2", accel), ("roll_sp_rad", sp.roll_rad),
                        ("pitch_sp_rad", sp.pitch_rad), ("thrust_sp", sp.thrust), ("avoid_active", avoid),
                        ("airspeed_mps", me.airspeed_mps)):
            self.rows[name].append(v)


#: obstacle-track labels of released UAVs: RELEASED_TRACK_BASE + uav id
RELEASED_TRACK_BASE: int = 100_000
#: telemetry position / velocity variance of a released UAV seen as an obstacle (m^2, m^2/s^2)
RELEASED_POS_VAR_M2: float = 1.0
RELEASED_VEL_VAR_M2PS2: float = 1.0


def released_tracks(t: float, states: dict, formation_ids) -> tuple[Track, ...]:
    """Issue 12: every UAV whose STATE says it is out of the formation (released) as an
    obstacle track from its own telemetry (position, velocity; a small diagonal covariance), so the
    formation keeps its separation from it through the avoidance stage (N-HSF, safety radius r_s)."""
    cov = np.diag([RELEASED_POS_VAR_M2] * 3 + [RELEASED_VEL_VAR_M2PS2] * 3)
    out = []
    for u in sorted(states):
        s = states[u]
        if u in formation_ids or getattr(s, "in_formation", True):
            continue
        est = ObstacleEstimate(time_s=t, position_enu_m=s.position_enu_m, velocity_enu_mps=s.velocity_enu_mps,
                               covariance=cov, status="ok", method="telemetry", n_sensors=1)
        out.append(Track(RELEASED_TRACK_BASE + int(u), est, t))
    return tuple(out)


def truth_key(keys, uav_id: int) -> str:
    """SITL only (issue 8): ``skyweave/<m>/uav/<id>/truth``, the UAV's state from its telemetry before
    any link impairment (a StateMsg), for the world's referee when the MAVLink link is impaired."""
    return f"{keys.base}/uav/{int(uav_id)}/truth"
