"""In-process mission runner on short scenarios (deadbeat follower, no torch): no collision with an
obstacle placed on a UAV's path, determinism, record round trip, envelope saturation (fixedwing)."""

import numpy as np
import pytest

from companion.envelope import load_envelope
from companion.scenario import loads_scenario
from sitl.mission import metrics as M
from sitl.mission.record import load_record
from companion.pipeline import plan as plan_mod
from sitl.mission.runner import FixedWingKinematics, run_mission

SHORT = """
name = "short"
duration_s = 30.0
dt_s = 1.0
seed = 7
[formation]
radius_m = 20.0
r_min_m = 5.0
r_s_m = 5.0
zeta_m = 0.5
muav_id = 1
orientation = "heading"
[[uav]]
id = 1
start_enu_m = [100.0, 20.0, 50.0]
start_vel_enu_mps = [16.0, 0.0, 0.0]
[[uav]]
id = 2
start_enu_m = [100.0, 0.0, 50.0]
start_vel_enu_mps = [16.0, 0.0, 0.0]
[[uav]]
id = 3
start_enu_m = [80.0, -20.0, 50.0]
start_vel_enu_mps = [16.0, 0.0, 0.0]
[[uav]]
id = 4
start_enu_m = [80.0, 20.0, 50.0]
start_vel_enu_mps = [16.0, 0.0, 0.0]
[[uav]]
id = 5
start_enu_m = [90.0, -10.0, 50.0]
start_vel_enu_mps = [16.0, 0.0, 0.0]
[leader]
start_enu_m = [100.0, 0.0, 50.0]
track_deg = 0.0
[[leader.segment]]
duration_s = 100.0
speed_mps = 16.0
climb_rate_mps = 0.0
[[obstacle]]
name = "head-on"
# on the VFT track of u_1 (beta = 0: 20 m ahead of the leader), closing head-on at 8 m/s
position_enu_m = [360.0, 0.3, 50.4]
velocity_enu_mps = [-8.0, 0.0, 0.0]
appear_s = 2.0
radius_m = 1.0
[follower]
kind = "deadbeat"
dynamics = "paper"
"""


def _short(**changes):
    s = loads_scenario(SHORT)
    return s.replace(**changes) if changes else s


def test_obstacle_on_the_path_no_collision():
    s = _short()
    rec = run_mission(s)
    summ = M.summarize(rec)
    # without avoidance the VFT of u_1 passes 0.5 m from the obstacle centre: avoidance must act
    assert rec["avoid_active"].any()
    cd = summ.collision_distance_m
    assert cd[0, 0] == pytest.approx(1.0 + 1.4478)
    assert not summ.collision, summ.min_obstacle_distance_m
    # and the UAVs keep the safety radius (minus the 1 s-cycle overshoot margin)
    assert summ.min_obstacle_distance_m.min() > cd.max()
    # avoidance does not break the formation spacing
    assert summ.inter_uav_min_m >= s.r_min_m - 1e-6


def test_without_avoidance_it_would_collide():
    from dataclasses import replace as dreplace

    s = _short()
    s = s.replace(avoidance=dreplace(s.avoidance, enabled=False), vfeo=dreplace(s.vfeo, enabled=False))
    rec = run_mission(s)
    assert M.summarize(rec).collision   # the referee sees the crossing


def test_same_seed_same_mission_and_record_roundtrip(tmp_path):
    a = run_mission(_short())
    b = run_mission(_short())
    for k in a.arrays:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    c = run_mission(_short(seed=8))
    assert not np.array_equal(a["est_pos_enu_m"], c["est_pos_enu_m"], equal_nan=True)
    a.save(tmp_path / "rec")
    r = load_record(tmp_path / "rec")
    for k in a.arrays:
        np.testing.assert_array_equal(a[k], r[k], err_msg=k)
    assert r.meta["scenario"] == "short" and list(r.events) == list(a.events)


def test_fixedwing_saturation_never_leaves_the_envelope(rng):
    env = load_envelope()
    dyn = FixedWingKinematics()
    P = 16
    pos = np.zeros((P, 3))
    vel = np.tile([25.0, 0.0, 0.0], (P, 1))
    x = dyn.initial(pos, vel)
    for _ in range(300):
        v_cmd = rng.normal(size=(P, 3)) * 60.0                       # wild commands, far outside the envelope
        out = dyn.step(pos, vel, x, v_cmd, 0.1)
        V = np.linalg.norm(vel, axis=1)
        assert np.all(np.abs(out.bank_rad) <= env.max_bank_rad + 1e-12)
        assert np.all(out.load_factor <= np.minimum(env.max_load_factor, env.stall_load_factor_at(V)) + 1e-9)
        assert np.all(out.load_factor >= env.min_load_factor - 1e-12)
        assert np.all(out.thrust_n >= 0.0) and np.all(out.thrust_n <= env.max_thrust_at(V) + 1e-9)
        pos, vel, x = out.position_enu_m, out.velocity_enu_mps, out.dyn_state
    assert np.all(np.isfinite(pos))


def test_planar_formation_sees_the_mirror_and_altitude_offsets_resolve_it():
    """A coplanar formation cannot tell the obstacle from its mirror image in the formation plane;
    +-1.5 m VFT altitude offsets make the fix unambiguous (errors in m, 20 dB, fixed seed)."""
    from dataclasses import replace as dreplace

    base = _short()
    worst_planar, worst_offset = 0.0, 0.0
    for z in (62.0, 38.0):   # 12 m above and 12 m below the formation plane, crossing well clear
        ob = dreplace(base.obstacles[0], position_enu_m=(300.0, 60.0, z), velocity_enu_mps=(-5.0, 0.0, 0.0))
        common = dict(obstacles=(ob,), avoidance=dreplace(base.avoidance, enabled=False),
                      vfeo=dreplace(base.vfeo, enabled=False), duration_s=20.0)
        planar = run_mission(base.replace(**common))
        offset = run_mission(base.replace(altitude_offsets_m=(0.0, 1.5, -1.5, 1.5, -1.5), **common))
        sl = slice(5, 20)   # formation settled (deadbeat) and obstacle tracked
        worst_planar = max(worst_planar, float(np.nanmedian(M.obstacle_errors(planar)[sl, 0])))
        worst_offset = max(worst_offset, float(np.nanmedian(M.obstacle_errors(offset)[sl, 0])))
    # planar: for one of the two sides the fix is the mirror, about 2 x 12 m off
    assert worst_planar > 15.0
    assert worst_offset < 1.0


def test_track_is_predicted_between_reports_with_growing_covariance():
    """Sensing every 2 s, control every 1 s: odd cycles carry the eq. (17) prediction, whose
    position uncertainty is larger than the fix it came from; events log track and avoidance."""
    from dataclasses import replace as dreplace

    s = _short()
    s = s.replace(sensing=dreplace(s.sensing, period_s=2.0))
    rec = run_mission(s)
    fresh = rec["est_fresh"][:, 0]
    have = np.isfinite(rec["est_sigma_p_m"][:, 0])
    ks = [k for k in range(3, 30) if have[k] and have[k - 1] and fresh[k - 1] and not fresh[k]]
    assert len(ks) >= 4
    for k in ks:
        assert rec["est_sigma_p_m"][k, 0] > rec["est_sigma_p_m"][k - 1, 0]
    kinds = {e["kind"] for e in rec.events}
    assert {"track-new", "avoid-start", "avoid-end"} <= kinds


def test_policy_track_frame_is_rotation_equivariant(rng):
    """The track-frame wrapper rotates inputs and the command consistently: for a rotation-
    equivariant law (here the deadbeat law written as a 'policy') it changes nothing."""
    from companion.awpf.observation import OBS_VEL, OBS_VFT, POS_SCALE_M, VEL_SCALE_MPS
    from sitl.mission.runner import PolicyFollower

    def law(obs):   # v = (vft - pos) + 0.5 v, from the normalised 13-vector
        return (obs[:, OBS_VFT] - obs[:, 0:3]) * POS_SCALE_M + 0.5 * obs[:, OBS_VEL] * VEL_SCALE_MPS

    plain = PolicyFollower(law, "law", 0.0, None)
    rot = PolicyFollower(law, "law", 0.0, 45.0)
    for _ in range(20):
        pos = rng.normal(size=(5, 3)) * 30.0
        vel = rng.normal(size=(5, 3)) * 10.0
        vft = rng.normal(size=(5, 3)) * 30.0
        lv = np.array([*rng.normal(size=2) * 15.0, 1.0])
        np.testing.assert_allclose(rot(pos, vel, vft, vft, lv), plain(pos, vel, vft, vft, lv), atol=1e-3)


def test_policy_speed_frame_is_galilean(rng):
    """The speed-frame wrapper (leader made to look 16 m/s) is a Galilean boost: for a law that only
    depends on relative position and velocity it changes nothing (look-ahead VFT shifted by c L)."""
    from companion.awpf.observation import OBS_VEL, OBS_VFT, POS_SCALE_M, VEL_SCALE_MPS
    from sitl.mission.runner import PolicyFollower

    def law(obs):   # v = (vft_ahead - pos) / 1 s + 0.5 v : invariant under v -> v + c iff L = 0.5 s
        return (obs[:, OBS_VFT] - obs[:, 0:3]) * POS_SCALE_M + 0.5 * obs[:, OBS_VEL] * VEL_SCALE_MPS

    plain = PolicyFollower(law, "law", 0.5, None, 0.0)
    boosted = PolicyFollower(law, "law", 0.5, None, 16.0)
    both = PolicyFollower(law, "law", 0.5, 45.0, 16.0)
    for _ in range(20):
        pos = rng.normal(size=(5, 3)) * 30.0 + 150.0
        vel = rng.normal(size=(5, 3)) * 5.0
        vft = pos + rng.normal(size=(5, 3)) * 3.0
        lv = np.array([*rng.normal(size=2) * 3.0, 1.0])
        ref = plain(pos, vel, vft, vft, lv)
        np.testing.assert_allclose(boosted(pos, vel, vft, vft, lv), ref, atol=2e-3)
        np.testing.assert_allclose(both(pos, vel, vft, vft, lv), ref, atol=2e-3)
    with pytest.raises(ValueError, match="speed_frame_mps"):
        PolicyFollower(law, "law", 0.5, None, -1.0)


def test_paper_chase_meets_s2_at_2_s():
    """The designed leader heads north-west (s1's direction): in the chase, s2 (1-6 s) comes within
    r_s of a UAV without avoidance; with avoidance it is triggered at 2 s (the paper's 2 s), no collision."""
    from dataclasses import replace as dreplace

    from companion.scenario import load_scenario

    s = load_scenario("paper")
    s = s.replace(duration_s=16.0, obstacles=s.obstacles[:1], follower=dreplace(s.follower, kind="deadbeat"))
    on = M.summarize(run_mission(s))
    off = M.summarize(run_mission(s.replace(avoidance=dreplace(s.avoidance, enabled=False),
                                            vfeo=dreplace(s.vfeo, enabled=False))))
    assert off.min_obstacle_distance_m[0].min() < s.r_s_m
    assert on.episodes and on.episodes[0].start_s == 2.0 and on.episodes[0].end_s <= 6.0
    assert not on.collision
    assert on.min_obstacle_distance_m[0].min() >= s.r_s_m - 0.1


def test_vfeo_optimum_worse_than_uniform_is_rejected_unless_paper_rule(monkeypatch):
    """``vfeo.reject_worse``: a VFEO optimum whose own eps_P is not below the uniform formation's
    is not flown (nominal VFTs, ``rejected``); with ``reject_worse = false`` (the paper) it is."""
    import dataclasses
    from types import SimpleNamespace

    import numpy as np

    from companion.records import ObstacleEstimate
    from companion.scenario import load_scenario
    from sitl.mission import runner

    scn = load_scenario("paper")
    path = scn.leader.path(20.0)
    t = 10.0
    nominal = runner.nominal_targets(scn, path, t + 1.0)
    est = ObstacleEstimate(time_s=t, position_enu_m=nominal.leader_position_enu_m + [15.0, 0.0, 0.0],
                           velocity_enu_mps=-path.velocity(t), covariance=np.eye(6) * 4.0)
    tr = runner.Track(index=0, estimate=est, last_fix_s=t)
    P = len(scn.uavs)
    state = runner.MissionState(step=10, time_s=t, position_enu_m=runner.nominal_targets(scn, path, t).targets_enu_m,
                                velocity_enu_mps=np.tile(path.velocity(t), (P, 1)), dyn_state=None,
                                targets=runner.nominal_targets(scn, path, t), tracks=(tr,),
                                range_var_m2=np.full(P, 1e-2), rate_var_m2ps2=np.full(P, 1e-2))
    far = dataclasses.replace(nominal, targets_enu_m=nominal.targets_enu_m + 40.0)
    monkeypatch.setattr(plan_mod, "plan_formation",
                        lambda *a, **k: (far, SimpleNamespace(eps_p_m=1e3), 1.0))      # worse than uniform (1.0)
    gate = dataclasses.replace(scn.vfeo, gating="always")
    pl = runner.plan_targets(scn.replace(vfeo=gate), path, state, t + 1.0, 30.0)
    assert pl.rejected and not pl.vfeo_triggered
    assert np.array_equal(pl.targets.targets_enu_m, pl.nominal.targets_enu_m)
    pl = runner.plan_targets(scn.replace(vfeo=dataclasses.replace(gate, reject_worse=False)), path, state, t + 1.0,
                             30.0)
    assert pl.vfeo_triggered and not pl.rejected
    assert np.allclose(pl.targets.targets_enu_m[:, :2], far.targets_enu_m[:, :2])
