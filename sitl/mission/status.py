"""Honest mission status and exit codes (issue 13 item 3).

``summary.json`` ``status`` is one of :data:`STATUSES` (or ``failed: <reason>``); the process
exit status of ``skyweave mission run`` is :func:`exit_code` of it: non-zero for everything but
``ok``, a lost UAV included (the mission goes on after a loss unless ``--stop-on-uav-loss``,
but it did not fly as planned). Precedence when several things happened: failed > interrupted >
collision > ground-impact > uav-lost > ok.

====  ==============================================
code  status
====  ==============================================
0     ok
1     failed: <reason>
2     usage error (bad flag or scenario; nothing started)
3     collision (a UAV within obstacle radius + half span)
4     uav-lost (a companion or autopilot process was lost)
5     ground-impact (a UAV below GROUND_IMPACT_AGL_M)
130   interrupted (Ctrl-C / SIGTERM)
====  ==============================================
"""

from __future__ import annotations

from companion.usage import EXIT_USAGE

OK, COLLISION, UAV_LOST, GROUND_IMPACT, INTERRUPTED = "ok", "collision", "uav-lost", "ground-impact", "interrupted"
FAILED_PREFIX = "failed: "
STATUSES = (OK, COLLISION, UAV_LOST, GROUND_IMPACT, INTERRUPTED, "failed: <reason>")

EXIT_CODES: dict[str, int] = {OK: 0, "failed": 1, "usage": EXIT_USAGE, COLLISION: 3, UAV_LOST: 4,
                              GROUND_IMPACT: 5, INTERRUPTED: 130}


def final_status(launcher_status: str | None, events: list[dict], lost_uavs) -> str:
    """The summary status from the launcher's own status (``ok``, ``interrupted`` or
    ``failed: ...``), the referee's events (``kind`` ``collision`` / ``ground-impact``) and the
    lost UAV ids."""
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
    return OK


def exit_code(status: str | None) -> int:
    """Process exit status of a mission ``status`` (module table); unknown: 1."""
    if status is None:
        return EXIT_CODES["failed"]
    if status.startswith("failed"):
        return EXIT_CODES["failed"]
    return EXIT_CODES.get(status, EXIT_CODES["failed"])
