"""Skyweave mesh: the Zenoh transport of the multi-process mission (zenoh is imported ONLY here).

Layers (bottom-up):

* :mod:`companion.mesh.keys` (pure): the key-expression scheme.
* :mod:`companion.mesh.bounds` (pure): every bound of the messages, one check per message
  type, used by the codec's encode (the sender raises, naming the field) and decode alike.
* :mod:`companion.mesh.codec` (pure, no zenoh): typed, versioned binary payloads (version 2:
  a fixed header that names the inbox entry even when the body is rejected).
* :mod:`companion.mesh.inbox` / :mod:`companion.mesh.lockstep` (pure): the per-cycle inbox
  (rejected = absent, at most 8 future cycles) and bounded, counted, named lockstep waits.
* :mod:`companion.mesh.session` (zenoh): session configuration (embedded router,
  clients with endpoints, no multicast scouting, short lease), :class:`MeshNode`
  (typed publish / validated subscribe with drop counters), liveliness tokens and
  :class:`PresenceTracker`.

Key-expression scheme (``<m>`` = mission name, ``[A-Za-z0-9_-]{1,64}``; ``<id>`` =
UAV id, decimal 1..65535)::

    skyweave/<m>/uav/<id>/state          companion -> all      STATE    (UavState + attitude, every cycle)
    skyweave/<m>/uav/<id>/report         companion -> MUAV     REPORTS  (range/Doppler reports of one sensing cycle, 0..8)
    skyweave/<m>/uav/<id>/detections     companion -> MUAV     DETECTIONS (issue 14, label-free: unlabelled CFAR list + own state)
    skyweave/<m>/uav/<id>/done           companion -> launcher DONE     (cycle barrier in lockstep)
    skyweave/<m>/world/echo/<id>         world -> companion    ECHO     (DM-RS channel matrices [K, M_J, N_J] complex64; sub 1: one scene channel, no labels)
    skyweave/<m>/world/done              world -> launcher, companions DONE
    skyweave/<m>/muav/vfts               MUAV -> companions    VFTS     (FormationTargets + VFEO decision)
    skyweave/<m>/muav/obstacle           MUAV -> companions    OBSTACLES(tracked estimates with 6x6 covariance)
    skyweave/<m>/muav/done               MUAV -> launcher, companions  DONE (+ the kinds it sent that cycle)
    skyweave/<m>/clock/tick              launcher -> all       TICK     (cycle k starts, lockstep)
    skyweave/<m>/alive/<role>/<id>       liveliness token per process (role: companion, muav, world, launcher)

A payload's sender id (in its header) must match the id in its key; a sample on a
key of one kind must carry that kind. Anything else is dropped and counted.
"""
