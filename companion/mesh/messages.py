"""Typed messages of the Skyweave mesh (pure dataclasses; wire format: :mod:`companion.mesh.codec`,
bounds: :mod:`companion.mesh.bounds`). Re-exported by :mod:`companion.mesh.codec`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.records import FormationTargets, ObstacleEstimate, RangeDopplerReport
from companion.tracking.records import DetectionList

#: Authority states a STATE message carries (companion.authority), wire codes = index.
AUTHORITY_CODES: tuple[str, ...] = ("engaged", "standby", "suspended", "released")

@dataclass(frozen=True)
class StateMsg:
    """A UAV's navigation state (ENU m, m/s; attitude rad, NED heading; airspeed m/s)."""

    uav_id: int
    cycle: int
    time_s: float
    position_enu_m: np.ndarray
    velocity_enu_mps: np.ndarray
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    airspeed_mps: float = 0.0
    #: issue 12: the companion's authority over its autopilot (AUTHORITY_CODES); the MUAV takes a
    #: ``released`` UAV out of the formation, the others deconflict against it
    authority: str = "engaged"

    @property
    def in_formation(self) -> bool:
        """Keeps its VFT: not released (standby: about to engage, e.g. the first cycles of a SITL
        mission; suspended: retaking its mode after the autopilot's timeout fallback)."""
        return self.authority != "released"


@dataclass(frozen=True)
class ReportsMsg:
    """The range/Doppler reports of one UAV for one sensing cycle; ``obstacle_indices[j]`` is the
    scenario obstacle whose echo gave ``reports[j]`` (the echo's association). Empty: no detection."""

    uav_id: int
    cycle: int
    time_s: float
    obstacle_indices: tuple[int, ...] = ()
    reports: tuple[RangeDopplerReport, ...] = ()


@dataclass(frozen=True)
class EchoMsg:
    """DM-RS channel matrices one UAV receives (eq. 26): ``channels [K, M_J, N_J] complex64``,
    one per obstacle in ``obstacle_indices``. ``scene`` (issue 14, ``[sensing] labels =
    "label-free"``): ONE channel ``[1, M_J, N_J]``, the sum of every reflector in view
    (:func:`sitl.echo.synthesize_scene`), with no labels (``obstacle_indices == ()``); on the wire
    the header's ``sub`` is 1."""

    uav_id: int
    cycle: int
    time_s: float
    obstacle_indices: tuple[int, ...]
    channels: np.ndarray
    scene: bool = False


@dataclass(frozen=True)
class DetectionsMsg:
    """One UAV's unlabelled detection list of one sensing cycle (issue 14, companion -> MUAV, key
    ``uav/<id>/detections``): its CFAR detections and its own navigation state at the instant
    (:class:`~companion.tracking.records.DetectionList`, whose ``uav_id`` is the sender's).
    Empty lists are sent too: the sensor's state predicts its friend echo in the others' maps."""

    uav_id: int
    cycle: int
    time_s: float
    detections: DetectionList


@dataclass(frozen=True)
class VftsMsg:
    """The MUAV's VFT allocation (valid at ``targets.time_s``) and its VFEO decision."""

    sender_id: int
    cycle: int
    targets: FormationTargets
    vfeo_triggered: bool = False
    predicted_eps_p_m: float = float("nan")
    vfeo_eps_p_m: float = float("nan")
    slot: int = 0       #: SLOT_NOW (VFTs at the cycle time), SLOT_AHEAD (follower target), SLOT_PLAN (VFEO, k+1)


SLOT_NOW, SLOT_AHEAD, SLOT_PLAN = 0, 1, 2


@dataclass(frozen=True)
class TrackMsg:
    index: int
    estimate: ObstacleEstimate
    last_fix_s: float


@dataclass(frozen=True)
class ObstaclesMsg:
    """The MUAV's obstacle tracks (estimate + 6x6 covariance) at ``time_s``."""

    sender_id: int
    cycle: int
    time_s: float
    tracks: tuple[TrackMsg, ...] = ()


@dataclass(frozen=True)
class TickMsg:
    """Cycle ``cycle`` starts at ``time_s`` (lockstep); the autopilots were granted ``n_steps``."""

    cycle: int
    time_s: float
    n_steps: int = 0


@dataclass(frozen=True)
class DoneMsg:
    """``role`` / ``sender_id`` finished cycle ``cycle`` (lockstep barrier). ``sent_kinds``: the
    inbox kinds (of :data:`companion.mesh.bounds.MANIFEST_KINDS`) it published in that cycle, so
    a receiver that has the DONE knows which of them will not come (Zenoh does not keep the order
    between keys: the DONE may arrive before the messages it lists, which are then waited for)."""

    role: str
    sender_id: int
    cycle: int
    time_s: float = 0.0
    sent_kinds: tuple[str, ...] = ()


Message = StateMsg | ReportsMsg | EchoMsg | VftsMsg | ObstaclesMsg | TickMsg | DoneMsg | DetectionsMsg
