"""Issue 14 must-show row 2, regression case: `fixedwing_clutter` seed 0 (label-free, ground clutter
CNR 20 dB, radar-equation SNR, 0.1 m^2 obstacles; 280 s of the 400 s mission).

Session 9 (tree 24f68c9): COLLISION, u_1 with s1 at 230.0 s (0.50 m). s1 appears at 222 s; its
track is initiated at 228 s and confirmed at 230 s, too late to avoid. Records: s1's echo is missed
by 2 of the 5 sensors until 225-228 s, and where detected its SNR estimate is 4-20 dB below the
radar equation (clutter in the same maps); the association needs 4 sensors. Not the ground-band seed
gate (s1 closes at 28 m/s, out of every sensor's band). The xfail reports XPASS when
the detector in clutter lets s1 be confirmed in time (then drop the mark). One mission, about 8 min.
"""

import pytest

from sitl.labelfree_jsbsim_bench import fly

pytestmark = [pytest.mark.sitl, pytest.mark.slow]


@pytest.mark.xfail(strict=False, reason="issue 14 row 2: s1 confirmed at its closest approach in clutter (seed 0)")
def test_clutter_seed0_no_collision(tmp_path):
    r = fly(0, "label-free", tmp_path, "fixedwing_clutter", 280.0)
    assert r["friend_track_cycles"] == 0
    assert not r["collision"], r["min_distance_m"]
