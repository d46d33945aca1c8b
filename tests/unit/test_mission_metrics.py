"""Mission metrics for the VFEO events: P(|e| < zeta) under a CRLB, NEES, the confidence trigger."""

import math

import numpy as np
import pytest
from scipy.stats import chi2

from companion.scenario import VfeoSpec
from sitl.mission import metrics as M


def test_prob_error_below_matches_chi2_closed_forms():
    # isotropic, eps_P = sqrt(tr C) = zeta: P(chi2_3 < 3)
    s2 = 0.5**2 / 3.0
    assert M.prob_error_below(np.eye(3) * s2, 0.5) == pytest.approx(chi2.cdf(3.0, 3), abs=0.01)
    # one dominant axis: P(|N(0, s)| < zeta) = erf(zeta / (s sqrt 2))
    c = np.diag([0.4**2, 1e-12, 1e-12])
    assert M.prob_error_below(c, 0.5) == pytest.approx(math.erf(0.5 / (0.4 * math.sqrt(2))), abs=0.01)
    # deterministic, and NaN for an unknown covariance
    assert M.prob_error_below(c, 0.5) == M.prob_error_below(c, 0.5)
    assert math.isnan(M.prob_error_below(np.full((3, 3), np.nan), 0.5))


def test_nees_of_crlb_distributed_errors_has_mean_3(rng):
    """Errors drawn from the covariance they are reported with: mean NEES 3 (chi^2_3), +-5 sigma."""
    n = 400
    a = rng.normal(size=(3, 3))
    c = a @ a.T + 0.1 * np.eye(3)
    e = rng.multivariate_normal(np.zeros(3), c, size=n)

    class Rec:
        arrays = {"est_pos_enu_m": e[:, None, :], "obstacle_pos_enu_m": np.zeros((n, 1, 3)),
                  "est_cov_pos_m2": np.broadcast_to(c, (n, 1, 3, 3)), "est_fresh": np.ones((n, 1), bool)}

        def __getitem__(self, k):
            return self.arrays[k]

    v = M.nees(Rec(), 0)
    assert v.size == n
    assert abs(v.mean() - 3.0) < 5 * math.sqrt(6.0 / n)


def test_vfeo_confidence_threshold():
    assert VfeoSpec().trigger_threshold_m(0.5) == 0.5            # the paper's rule
    th = VfeoSpec(confidence=0.9).trigger_threshold_m(0.5)
    # an isotropic error with eps_P = th is within zeta with probability 0.9
    assert chi2.cdf(0.5**2 / (th**2 / 3.0), 3) == pytest.approx(0.9, abs=1e-9)
    assert th == pytest.approx(0.5 * 0.693, abs=1e-3)
