import numpy as np
import pytest

from companion.guidance import avoidance as av


def test_avoidance_velocity_hand_point():
    # UAV 3 m east of the obstacle, r_s = 5 m, lambda = 2 /s -> 2*(5-3) = 4 m/s east
    v1, active = av.avoidance_velocity([3.0, 0.0, 0.0], [0.0, 0.0, 0.0], 5.0, 2.0)
    np.testing.assert_allclose(v1, [[4.0, 0.0, 0.0]], atol=1e-12)
    assert active.tolist() == [True]
    v1, active = av.avoidance_velocity([0.0, 6.0, 0.0], [0.0, 0.0, 0.0], 5.0, 2.0)
    np.testing.assert_allclose(v1, 0.0)
    assert active.tolist() == [False]


def test_projector_idempotent_and_kills_direction(rng):
    d = rng.normal(size=(20, 3))
    r_hat = d / np.linalg.norm(d, axis=1, keepdims=True)
    p = av.null_space_projector(r_hat)
    np.testing.assert_allclose(p @ p, p, atol=1e-12)
    np.testing.assert_allclose(np.swapaxes(p, 1, 2), p, atol=1e-15)
    np.testing.assert_allclose(np.einsum("pij,pj->pi", p, r_hat), 0.0, atol=1e-12)
    # hand point: r_hat = x -> projector diag(0, 1, 1)
    np.testing.assert_allclose(av.null_space_projector([1.0, 0, 0])[0], np.diag([0.0, 1.0, 1.0]))


def test_nhsf_hand_point():
    # UAV at (3,0,0), obstacle at origin, path velocity (-10, 5, 1) points into the obstacle
    out = av.nhsf_fuse([-10.0, 5.0, 1.0], [3.0, 0.0, 0.0], [0.0, 0.0, 0.0], safety_radius_m=5.0, gain_per_s=1.0)
    # v1 = (1,0,0)*1*(5-3) = (2,0,0); projected v3 = (0,5,1)
    np.testing.assert_allclose(out.velocity_enu_mps, [[2.0, 5.0, 1.0]], atol=1e-12)
    # outside r_s the path velocity passes unchanged
    out = av.nhsf_fuse([-10.0, 5.0, 1.0], [30.0, 0.0, 0.0], [0.0, 0.0, 0.0], safety_radius_m=5.0, gain_per_s=1.0)
    np.testing.assert_allclose(out.velocity_enu_mps, [[-10.0, 5.0, 1.0]])


def test_nhsf_toward_keeps_receding_component():
    out = av.nhsf_fuse([10.0, 0.0, 0.0], [3.0, 0.0, 0.0], [0.0, 0.0, 0.0], safety_radius_m=5.0,
                       gain_per_s=1.0, projection="toward")
    np.testing.assert_allclose(out.velocity_enu_mps, [[12.0, 0.0, 0.0]])
    paper = av.nhsf_fuse([10.0, 0.0, 0.0], [3.0, 0.0, 0.0], [0.0, 0.0, 0.0], safety_radius_m=5.0, gain_per_s=1.0)
    np.testing.assert_allclose(paper.velocity_enu_mps, [[2.0, 0.0, 0.0]])


def test_fused_velocity_never_closes_inside_safety_radius(rng):
    u = rng.uniform(-4, 4, size=(500, 3))
    n = np.linalg.norm(u, axis=1)
    u = u[(n > 0.1) & (n < 5.0)]  # inside the safety radius r_s = 5 m
    v3 = rng.normal(scale=20.0, size=u.shape)
    for projection in ("paper", "toward"):
        out = av.nhsf_fuse(v3, u, np.zeros(3), safety_radius_m=5.0, gain_per_s=1.0, projection=projection)
        r_hat = u / np.linalg.norm(u, axis=1, keepdims=True)
        radial = np.einsum("pi,pi->p", r_hat, out.velocity_enu_mps)
        assert np.all(radial >= -1e-9)


def test_bad_inputs():
    with pytest.raises(ValueError, match="coincides"):
        av.avoidance_velocity([0.0, 0, 0], [0.0, 0, 0], 5.0, 1.0)
    with pytest.raises(ValueError, match="safety_radius_m"):
        av.avoidance_velocity([1.0, 0, 0], [0.0, 0, 0], -5.0, 1.0)
    with pytest.raises(ValueError, match="finite"):
        av.nhsf_fuse([np.nan, 0, 0], [1.0, 0, 0], [0.0, 0, 0], safety_radius_m=5.0, gain_per_s=1.0)
    with pytest.raises(ValueError, match="shape"):
        av.nhsf_fuse(np.zeros((2, 3)), [1.0, 0, 0], [0.0, 0, 0], safety_radius_m=5.0, gain_per_s=1.0)
    with pytest.raises(ValueError, match="projection"):
        av.nhsf_fuse([1.0, 0, 0], [1.0, 0, 0], [0.0, 0, 0], safety_radius_m=5.0, gain_per_s=1.0, projection="x")
    with pytest.raises(ValueError, match="dt_s"):
        av.acceleration_command([1.0, 0, 0], [0.0, 0, 0], 0.0)
    np.testing.assert_allclose(av.acceleration_command([1.0, 0, 0], [0.0, 0, 0], 0.5), [[2.0, 0, 0]])
