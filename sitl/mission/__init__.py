"""The mission: the whole pipeline of the paper (Sections II-V) composed cycle by cycle.

* :mod:`sitl.mission.runner`   - pure per-cycle steps and the fast in-process runner ``run_mission``.
* :mod:`companion.guidance.nhsf` - avoidance trigger, N-HSF step (eq. 61-63), collision cone, deconfliction.
* :mod:`sitl.mission.record`   - the mission record (``.npz`` + ``.json``) and its loader.
* :mod:`sitl.mission.metrics`  - collision referee, distances, following error, avoidance / VFEO events.
* :mod:`sitl.mission.reproduce` - the old entry point of ``skyweave reproduce`` (now the package :mod:`sitl.reproduce`).
"""
