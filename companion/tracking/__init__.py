"""Label-free multi-sensor tracking at the MUAV (issue 14, item 3).

Pure cores: :mod:`.records` (the typed ``DetectionList`` a companion sends, the ``Scan`` the
MUAV assembles, ``TrackState`` / ``TrackerEvent``), :mod:`.friends` (friend-echo rejection),
:mod:`.associate` (cross-sensor association with ghost rejection), :mod:`.tracks` (M-of-N
track management), :mod:`.gospa` (the GOSPA metric). No truth, no pymavlink / zenoh / jsbsim.
"""
