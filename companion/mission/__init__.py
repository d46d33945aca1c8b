"""The mission: the whole pipeline of the paper (Sections II-V) composed cycle by cycle.

* :mod:`companion.mission.runner`   - pure per-cycle steps and the fast in-process runner ``run_mission``.
* :mod:`companion.mission.guidance` - avoidance trigger, N-HSF step (eq. 61-63), collision cone, deconfliction.
* :mod:`companion.mission.record`   - the mission record (``.npz`` + ``.json``) and its loader.
* :mod:`companion.mission.metrics`  - collision referee, distances, following error, avoidance / VFEO events.
* :mod:`companion.mission.reproduce` - ``skyweave reproduce``: the paper's Section VI, figures and table.
"""
