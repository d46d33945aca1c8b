"""The per-cycle pipeline, one pure function per stage, shared by the companion processes, the
MUAV and the in-process runner (``sitl.mission.runner``):

* :mod:`~companion.pipeline.sense`     - echo channels -> range / range-rate reports (eq. 27-39)
* :mod:`~companion.pipeline.track`     - reports -> TWLS fixes (eq. 40-55) -> tracks (eq. 17)
* :mod:`~companion.pipeline.plan`      - VFTs (eq. 10-12) and the VFEO decision (eq. 56-59)
* :mod:`~companion.pipeline.followers` - path follower v3 (AWPF actor or the analytic law)
* :mod:`~companion.pipeline.guide`     - VFEO velocity, avoidance and N-HSF (eq. 61-63)
* :mod:`~companion.pipeline.actuate`   - velocity command -> acceleration -> attitude setpoint
* :mod:`~companion.pipeline.types`     - the typed records between them

Nothing here reads ground truth.
"""
