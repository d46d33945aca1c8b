"""Glue between :class:`companion.link.AutopilotLink` and the pure :class:`companion.authority.Authority`
(issue 12): the cycle's :class:`AuthorityObservation` from what the link received, and the
cycle's output applied to the link (mode request, STATUSTEXT to the pilot's GCS). No math; the link
is used only through its attributes and methods (a fake with the same names works in tests).
"""

from __future__ import annotations

import logging

from companion.authority import AuthorityObservation, AuthorityOutput, EngageSource

__all__ = ["observe_link", "apply_output", "MAV_SEVERITY_WARNING", "MAV_SEVERITY_NOTICE"]

log = logging.getLogger("companion.authority")

MAV_SEVERITY_WARNING: int = 4
MAV_SEVERITY_NOTICE: int = 5

_SOURCES = {"command": EngageSource.COMMAND, "parameter": EngageSource.PARAMETER}


def observe_link(link, time_s: float, *, link_lost: bool, setpoints_starved: bool = False,
                 hold_mode: str | None = None, mission_start: bool = False,
                 fallback_reported: bool = False) -> AuthorityObservation:
    """This cycle's observation: mode name / armed (the autopilot component's HEARTBEAT, via the
    link), altitude above home (GLOBAL_POSITION_INT.relative_alt, m), airspeed (VFR_HUD, m/s), the
    RC_CHANNELS raw values (us) and the engage / disengage requests the link queued (consumed).
    ``mission_start``: the SITL launcher's start counts as an engage request."""
    g = link.last.get("GLOBAL_POSITION_INT")
    v = link.last.get("VFR_HUD")
    rc = link.last.get("RC_CHANNELS")
    eng, dis = [], []
    for r in link.pop_companion_requests():
        (eng if r.engage else dis).append(_SOURCES.get(r.source, EngageSource.COMMAND))
    if mission_start:
        eng.append(EngageSource.MISSION_START)
    chans = None
    if rc is not None:
        chans = tuple(int(getattr(rc, f"chan{k}_raw")) for k in range(1, int(rc.chancount or 18) + 1)
                      if hasattr(rc, f"chan{k}_raw"))
    return AuthorityObservation(
        time_s=float(time_s), mode=link.autopilot_mode_name, armed=bool(link.armed),
        alt_agl_m=None if g is None else g.relative_alt / 1000.0,
        airspeed_mps=None if v is None else float(v.airspeed),
        link_lost=bool(link_lost), setpoints_starved=bool(setpoints_starved), fallback_reported=bool(fallback_reported),
        engage=tuple(eng), disengage=tuple(dis), rc_channels_us=chans, hold_mode=hold_mode)


def apply_output(link, out: AuthorityOutput, uav_id: int | None = None) -> list[dict]:
    """Send the cycle's mode request (DO_SET_MODE through the link's dialect), tell the pilot's GCS
    every transition and refusal (STATUSTEXT), log them; returns their records (for the run's events)."""
    if out.request_mode is not None:
        link.request_mode_named(out.request_mode)
    recs = []
    for tr in out.transitions:
        log.warning("uav %s authority %s -> %s: %s", uav_id, tr.from_state.value, tr.to_state.value, tr.cause)
        link.statustext(MAV_SEVERITY_NOTICE, f"companion {tr.to_state.value}: {tr.cause}")
        recs.append({**tr.to_record(), "uav_id": uav_id})
    for rf in out.refusals:
        log.warning("uav %s %s", uav_id, rf.reason)
        link.statustext(MAV_SEVERITY_WARNING, rf.reason)
        recs.append({**rf.to_record(), "uav_id": uav_id})
    return recs
