"""The companion's failsafes and authority step (issue 8 / 12 / 13), a mixin of
:class:`companion.companion_proc.Companion` (split out of it unchanged).

* :meth:`CompanionFailsafes.autopilot_failsafe`: autopilot link lost / restored, mode and armed
  as seen in the autopilot's HEARTBEAT (events);
* :meth:`CompanionFailsafes.authority_step`: this cycle's :class:`companion.authority.AuthorityOutput`;
* :meth:`CompanionFailsafes.states_failsafe` / ``vfts_failsafe`` / ``obstacles_failsafe``: the
  last known STATE / VFTS / OBSTACLES where the mesh lost them (the pure predictions are
  :mod:`companion.failsafe`).

It uses the attributes the process sets up (``link``, ``auth``, ``fs``, ``events``, ``latest``, ...).
"""

from __future__ import annotations

from dataclasses import replace

from pymavlink import mavutil

from companion import events as ev
from companion.authority import AuthorityState
from companion.authority_link import apply_output, observe_link
from companion.companion_setup import STATUSTEXT_FALLBACK
from companion.failsafe import (
    leader_turn_rate,
    predict_tracks,
    propagate_state,
    propagate_targets,
    retarget_to_leader,
)
from companion.guidance.air_leader import air_leader_hold

#: our HEARTBEAT.system_status by authority state (what a GCS shows for the companion)
HB_STATUS: dict[AuthorityState, int] = {
    AuthorityState.STANDBY: mavutil.mavlink.MAV_STATE_STANDBY, AuthorityState.ENGAGED: mavutil.mavlink.MAV_STATE_ACTIVE,
    AuthorityState.SUSPENDED: mavutil.mavlink.MAV_STATE_CRITICAL,
    AuthorityState.RELEASED: mavutil.mavlink.MAV_STATE_STANDBY}

#: --engage mission-start: the start counts as an engage request for this long while the first
#: telemetry arrives (each refusal is logged; the first accepted one engages) (s)
MISSION_START_WINDOW_S: float = 2.0


class CompanionFailsafes:
    """Failsafes and the authority step of one companion (a mixin: the process owns the state)."""

    # ------------------------------------------------------------------ failsafes (issue 8)
    def autopilot_failsafe(self, t: float) -> None:
        """Autopilot link lost (no message for ``failsafe.autopilot_timeout_s``: every autopilot
        message counts as a heartbeat, it streams at 10 Hz) / restored, and the mode as seen in the
        autopilot component's HEARTBEAT (events). Who may command: :meth:`authority_step`."""
        fs, link = self.fs, self.link
        age = t - link.last_rx_s
        if self._link_lost is None and age > fs.autopilot_timeout_s + 1e-9:
            self._link_lost = t
            self.events.append(ev.AutopilotLinkLost(t, self.uid, link.last_rx_s).as_dict())
        elif self._link_lost is not None and age <= fs.autopilot_timeout_s + 1e-9:
            self.events.append(ev.AutopilotLinkRestored(t, self.uid, t - self._link_lost).as_dict())
            self._link_lost = None
        mode = link.autopilot_mode
        if mode is not None and mode != self._mode_seen:
            self.events.append(ev.AutopilotMode(t, self.uid, link.autopilot_mode_name, bool(link.armed)).as_dict())
            self._mode_seen = mode
        if link.autopilot_mode is not None and bool(link.armed) != self._armed_seen:
            self.events.append(ev.AutopilotArmed(t, self.uid, bool(link.armed)).as_dict())
            self._armed_seen = bool(link.armed)

    def authority_step(self, k: int, t: float):
        """This cycle's :class:`companion.authority.AuthorityOutput` (issue 12): observation from the
        link, the mode request / STATUSTEXT applied, transitions and refusals into the events."""
        link = self.link
        # our own setpoints starved: we were commanding, yet the last setpoint is older than the
        # autopilot's setpoint timeout (a stalled loop); a lost uplink shows as the SITL's STATUSTEXT
        prev = self._auth_out
        starved = (prev is not None and (prev.may_command or prev.prestream)
                   and t - self._last_sp_t > self.dialect.setpoint_timeout_s + 1e-9)
        stx = link.last.get("STATUSTEXT")
        reported = False
        if stx is not None and stx is not self._stx_seen:
            self._stx_seen = stx
            text = stx.text if isinstance(stx.text, str) else bytes(stx.text).decode("ascii", "replace")
            reported = any(f in text for f in STATUSTEXT_FALLBACK)
        obs = observe_link(link, t, link_lost=self._link_lost is not None, setpoints_starved=starved,
                           hold_mode="LOITER" if self._muav_loiter else None,
                           mission_start=(self.args.engage == "mission-start" and self.auth.state ==
                                          AuthorityState.STANDBY and not self.auth.history
                                          and t <= self._t0 + MISSION_START_WINDOW_S + 1e-9),
                           fallback_reported=reported)
        out = self.auth.step(obs)
        if out.request_mode is not None:
            self.events.append(ev.ModeRequest(t, self.uid, out.request_mode).as_dict())
        self.events += apply_output(link, out, self.uid)
        for tr in out.transitions:      # issue 8's failsafe events: the timeout fallback and its retake
            if tr.to_state == AuthorityState.SUSPENDED:
                self._guided_lost = t
                self.events.append(ev.GuidedLost(t, self.uid, link.autopilot_mode_name).as_dict())
            elif tr.from_state == AuthorityState.SUSPENDED and tr.to_state == AuthorityState.ENGAGED:
                self.events.append(ev.GuidedRestored(
                    t, self.uid, t - (self._guided_lost if self._guided_lost is not None else t)).as_dict())
                self._guided_lost = None
        self._auth_out = out
        link.hb_system_status = HB_STATUS[out.state]
        return out

    def states_failsafe(self, t: float, states: dict) -> dict:
        """The other UAVs' states where their STATE was lost: the last known one propagated with
        constant velocity, for up to ``failsafe.state_timeout_s``."""
        out = dict(states)
        for u in self.companions():
            if u in out:
                continue
            last = self.latest.get(("state", u))
            if last is not None and t - last.time_s <= self.fs.state_timeout_s + 1e-9:
                out[u] = replace(last, time_s=t, position_enu_m=propagate_state(
                    last.position_enu_m, last.velocity_enu_mps, t - last.time_s))
        return out

    def vfts_failsafe(self, t: float, now_msg, ahead_msg):
        """VFTs (now, ahead) for this cycle: the delivered ones, else the last ones propagated with the
        leader's last known motion (:func:`companion.failsafe.propagate_targets`) while the MUAV is
        silent for less than ``failsafe.vft_hold_s``; then None (LOITER, event ``vft-hold-expired``).
        Events ``muav-lost`` (silent for ``muav_timeout_s``) and ``muav-restored``."""
        fs, dt = self.fs, self.scn.dt_s
        if now_msg is not None:
            old = self._vft[0]
            if old is not None and now_msg.cycle > old.cycle:
                self._turn_rate = leader_turn_rate(old.targets, now_msg.targets)
            if old is None or now_msg.cycle >= old.cycle:
                self._vft[0] = now_msg
        if ahead_msg is not None and (self._vft[1] is None or ahead_msg.cycle >= self._vft[1].cycle):
            self._vft[1] = ahead_msg
        last = self._vft[0]
        if last is None or self._vft[1] is None:
            return None
        age = t - last.cycle * dt
        if age > fs.muav_timeout_s + 1e-9 and self._muav_lost is None:
            self._muav_lost = t
            self.events.append(ev.MuavLost(t, self.uid, last.cycle * dt).as_dict())
        if now_msg is not None and self._muav_lost is not None and age <= fs.muav_timeout_s + 1e-9:
            self.events.append(ev.MuavRestored(t, self.uid, t - self._muav_lost, self._muav_loiter).as_dict())
            self._muav_lost = None
            self._muav_loiter = False
        if age > fs.vft_hold_s + 1e-9:
            if not self._muav_loiter:
                self._muav_loiter = True
                self.events.append(ev.VftHoldExpired(t, self.uid, "LOITER").as_dict())
            return None
        out = {}
        for slot in (0, 1):
            m = self._vft[slot]
            tau = t - m.cycle * dt
            planned = self._planned_leader_state(m.targets, m.targets.time_s + tau) \
                if tau > 1e-9 and fs.vft_hold_reference == "planned" else None
            if planned is not None:
                m = replace(m, targets=retarget_to_leader(m.targets, m.targets.time_s + tau, *planned,
                                                          self.scn.orientation))
            elif tau > 1e-9:
                m = replace(m, targets=propagate_targets(m.targets, m.targets.time_s + tau, self._turn_rate,
                                                         self.scn.orientation))
            out[slot] = m
        return out

    def _planned_leader_state(self, held, time_s: float):
        """The virtual leader's ``(position [3] m, velocity [3] m/s)`` ENU at ``time_s`` for the planned
        hold of the VFTs ``held``. Ground path: the scenario's precomputed path. Air-mass leader
        (``[leader] speed_reference = "air"``, issue 15): the leader state the MUAV last sent with
        ``held`` carried on in the air mass (:func:`companion.guidance.air_leader.air_leader_hold`)
        with this companion's own air-data wind estimate (its actuator's; no world truth). None (the
        caller propagates the last motion instead) where ``held`` is off the leader's 0.1 s grid."""
        leader = self.scn.leader
        if leader.speed_reference == "air":
            act = getattr(self, "actuator", None)
            wind = act.wind_enu_mps if act is not None else (0.0, 0.0, 0.0)
            try:
                return air_leader_hold(leader, held.time_s, held.leader_position_enu_m,
                                       held.leader_velocity_enu_mps, time_s, wind)
            except ValueError:
                return None
        path = self._planned_leader_path()
        return path.position(time_s), path.velocity(time_s)

    def _planned_leader_path(self):
        """The scenario's virtual-leader path (``failsafe.vft_hold_reference = "planned"``), built once."""
        if getattr(self, "_leader_path", None) is None:
            self._leader_path = self.scn.leader.path(self.scn.duration_s + 60.0)
        return self._leader_path

    def obstacles_failsafe(self, t: float, msg):
        """OBSTACLES for this cycle: the delivered ones, else the last ones predicted to ``t`` with
        eq. (17) and its growing covariance, for up to ``failsafe.obstacle_hold_s``."""
        if msg is not None:
            if self._obs_last is None or msg.cycle >= self._obs_last.cycle:
                self._obs_last = msg
            return msg
        last = self._obs_last
        if last is None or t - last.time_s > self.fs.obstacle_hold_s + 1e-9:
            return None
        return replace(last, time_s=t, tracks=predict_tracks(last.tracks, t, self.scn.sensing.accel_var_m2ps4))
