"""Honest mission status and exit codes (issue 13 item 3).

``summary.json`` ``status`` is one of :data:`STATUSES` (or ``failed: <reason>``); the process
exit status of ``skyweave mission run`` is :func:`exit_code` of it: non-zero for everything but
``ok``, a lost UAV included (the mission goes on after a loss unless ``--stop-on-uav-loss``,
but it did not fly as planned). Precedence when several things happened: failed > interrupted >
collision > ground-impact > uav-lost > degraded > ok.

``degraded`` (issue 13 item 2, row 3): a failsafe fired (:data:`FAILSAFE_ONSET_KINDS`: MUAV lost,
autopilot link lost, GUIDED lost to the autopilot's fallback, VFT hold expired, a UAV's reports
lost or the UAV dropped for a stale STATE) in a mission where no fault was injected (no
``[links]`` impairment delivered any fault): something in the mission failed that nobody asked
for (a hung MUAV, a stalled process). Where faults were injected, the failsafes are the expected
response: counted in ``summary.json`` ``failsafes`` and the status stays as it is.

====  ==============================================
code  status
====  ==============================================
0     ok
1     failed: <reason>
2     usage error (bad flag or scenario; nothing started)
3     collision (a UAV within obstacle radius + half span)
4     uav-lost (a companion or autopilot process was lost, or a UAV left the formation for good:
      its companion's authority ended ``released`` - disarmed, a pilot / GCS mode change,
      a disengage - and was not engaged again by the end; :func:`released_uavs`)
5     ground-impact (a UAV below GROUND_IMPACT_AGL_M)
6     degraded (a failsafe fired although no fault was injected)
130   interrupted (Ctrl-C / SIGTERM)
====  ==============================================
"""

from __future__ import annotations

from companion.usage import EXIT_USAGE

OK, COLLISION, UAV_LOST, GROUND_IMPACT, INTERRUPTED = "ok", "collision", "uav-lost", "ground-impact", "interrupted"
DEGRADED = "degraded"
FAILED_PREFIX = "failed: "
STATUSES = (OK, COLLISION, UAV_LOST, GROUND_IMPACT, DEGRADED, INTERRUPTED, "failed: <reason>")

EXIT_CODES: dict[str, int] = {OK: 0, "failed": 1, "usage": EXIT_USAGE, COLLISION: 3, UAV_LOST: 4,
                              GROUND_IMPACT: 5, DEGRADED: 6, INTERRUPTED: 130}

#: failsafe events that mark the START of a failsafe episode (their ``-restored`` partners end it)
FAILSAFE_ONSET_KINDS: frozenset[str] = frozenset({"muav-lost", "autopilot-link-lost", "guided-lost",
                                                  "vft-hold-expired", "reports-lost", "uav-dropped"})


def failsafe_counts(events: list[dict]) -> dict[str, int]:
    """``{kind: count}`` of the failsafe onsets (:data:`FAILSAFE_ONSET_KINDS`) among ``events``."""
    out: dict[str, int] = {}
    for e in events:
        k = e.get("kind")
        if k in FAILSAFE_ONSET_KINDS:
            out[k] = out.get(k, 0) + 1
    return dict(sorted(out.items()))


def released_uavs(events: list[dict]) -> dict[int, str]:
    """``{uav id: cause}`` of the UAVs whose companion's LAST authority transition (events of kind
    ``authority``: ``uav_id``, ``to``, ``cause``, ``time_s``) went to ``released``: the UAV left the
    formation and was not engaged again before the end (disarmed, a pilot or GCS mode change, a
    disengage, an engage that timed out). The MUAV flies the formation without it (issue 12), so the
    mission did not fly as planned: :func:`final_status` counts it as lost (issue 13 item 2: "the
    MUAV treats that UAV as lost"; a disarmed UAV gliding down without reaching the ground before
    the end used to end ``ok``). Pure."""
    last: dict[int, dict] = {}
    for e in sorted((e for e in events if e.get("kind") == "authority" and "uav_id" in e),
                    key=lambda e: e.get("time_s", 0.0)):
        last[int(e["uav_id"])] = e
    return {u: str(e.get("cause", "")) for u, e in sorted(last.items()) if e.get("to") == "released"}


def final_status(launcher_status: str | None, events: list[dict], lost_uavs, faults_injected: int = 0) -> str:
    """The summary status from the launcher's own status (``ok``, ``interrupted`` or
    ``failed: ...``), the referee's events (``kind`` ``collision`` / ``ground-impact``), the
    lost UAV ids and the failsafe events (``degraded`` where one fired and ``faults_injected``,
    the number of injected link faults, is 0)."""
    s = launcher_status or f"{FAILED_PREFIX}no status recorded"
    if s.startswith("failed") or s == INTERRUPTED:
        return s
    if s not in (OK, UAV_LOST):
        return f"{FAILED_PREFIX}unknown launcher status {s!r}"
    kinds = {e.get("kind") for e in events}
    if COLLISION in kinds:
        return COLLISION
    if GROUND_IMPACT in kinds:
        return GROUND_IMPACT
    if lost_uavs or s == UAV_LOST:
        return UAV_LOST
    if failsafe_counts(events) and not faults_injected:
        return DEGRADED
    return OK


def exit_code(status: str | None) -> int:
    """Process exit status of a mission ``status`` (module table); unknown: 1."""
    if status is None:
        return EXIT_CODES["failed"]
    if status.startswith("failed"):
        return EXIT_CODES["failed"]
    return EXIT_CODES.get(status, EXIT_CODES["failed"])
