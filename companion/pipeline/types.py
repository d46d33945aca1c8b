"""Typed records that flow between the per-cycle pipeline stages (:mod:`companion.pipeline`).

No ground truth appears in any of them: they are what the companions and the MUAV know.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.records import FormationTargets, ObstacleEstimate


@dataclass(frozen=True)
class PlanResult:
    """VFTs for ``t_{k+1}`` and the VFEO decision."""

    nominal: FormationTargets               #: uniform VFTs (eq. 10-12)
    targets: FormationTargets               #: what the MUAV sends (VFEO's or the nominal)
    predicted_eps_p_m: float                #: eq. (56) at k+1 for the nominal VFTs (nan: no track)
    vfeo_triggered: bool
    vfeo_eps_p_m: float                     #: eq. (56) at k+1 at VFEO's optimum (nan if not run)
    obstacle_index: int                     #: obstacle that drove the decision (-1: none)
    error: str = ""                         #: VFEO solver failure (nominal VFTs kept)
    rejected: bool = False                  #: VFEO ran but its optimum was not better than the nominal
                                            #: VFTs (``vfeo.reject_worse``): nominal VFTs kept


@dataclass(frozen=True)
class GuidanceResult:
    """Velocities of one cycle (``[P, 3]`` ENU m/s) and flags ``[P]``."""

    v_path_enu_mps: np.ndarray              #: v3 (AWPF)
    v_sense_enu_mps: np.ndarray             #: v2 (VFEO)
    v_cmd_enu_mps: np.ndarray               #: fused v (eq. 63), before the dynamics' limits
    avoid_active: np.ndarray                #: [P] bool, any obstacle
    predicted_min_distance_m: np.ndarray    #: [P], nearest obstacle, coming cycle


@dataclass(frozen=True)
class Track:
    """The MUAV's belief about one obstacle (last fix or its eq. 17 prediction)."""

    index: int                              #: association label (the echo's label)
    estimate: ObstacleEstimate
    last_fix_s: float
    starved_s: float = 0.0                  #: time without a fix because reports were lost on links


@dataclass(frozen=True)
class MissionState:
    """Everything that carries from one cycle to the next."""

    step: int
    time_s: float
    position_enu_m: np.ndarray              #: [P, 3]
    velocity_enu_mps: np.ndarray            #: [P, 3]
    dyn_state: np.ndarray | None            #: [P, 6] point-mass state (fixedwing) or None
    targets: FormationTargets               #: VFTs valid at time_s
    tracks: tuple[Track, ...] = ()
    range_var_m2: np.ndarray | None = None  #: [P] last per-UAV variances (for VFEO)
    rate_var_m2ps2: np.ndarray | None = None
    #: the label-free tracker's memory (``[sensing] labels = "label-free"``; None otherwise or
    #: before the first sensing instant): its tentative and confirmed tracks
    tracker: object | None = None
