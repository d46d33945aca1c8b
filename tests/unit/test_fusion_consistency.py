"""NEES consistency of the fusion output (both models) and the honest mirror ambiguity.

Consistent estimator: over N draws the mean NEES (3 dof, position and velocity separately) lies in
the chi-square 95 % interval for the mean, ``chi2.ppf([0.025, 0.975], 3N) / N`` ([2.79, 3.22] for
N = 500), widened by 0.15 for the linearisation (stated tolerance); the fraction of draws beyond the
3-sigma-equivalent NEES (chi2_3 99.73 % point, 14.16) is at most 1.5 % (0.27 % expected; the
binomial 99.9 % bound for N = 500 is 1.2 %). The prior is drawn from its own covariance (2 m, 1 m/s).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from companion.fusion.mirror import covering_covariance, mirror_probability, reflect_state
from companion.fusion.twls import fuse_reports
from tests.unit.fusion_cases import S_TRUE, SD_TRUE, consistent_prior, formation, nees, reports

N = 500
SLACK = 0.15
F3SIG = chi2.ppf(0.9973, 3)
MAX_BEYOND_3SIG = 0.015
#: "4 claimed sigma" in 3-D: the NEES with the tail probability of a 1-D 4-sigma event (6.3e-5), 22.3.
F4SIG = chi2.isf(2 * (1 - 0.9999683), 3)


def _run(flatness, snr_db, model, n=N, s=S_TRUE, sd=SD_TRUE, seed=0):
    u, ud = formation(flatness)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        est, _ = fuse_reports(reports(u, ud, s, sd, snr_db, rng), consistent_prior(s, sd, rng), model=model)
        out.append((est.status,) + nees(est, s, sd))
    return out


def _check(rows, n=N):
    st = [r[0] for r in rows]
    assert st.count("ok") == n, {k: st.count(k) for k in set(st)}
    lo, hi = chi2.ppf([0.025, 0.975], 3 * n) / n
    for col in (1, 2):
        v = np.array([r[col] for r in rows])
        assert lo - SLACK < v.mean() < hi + SLACK, (col, v.mean(), lo, hi)
        assert (v > F3SIG).mean() <= MAX_BEYOND_3SIG, (col, (v > F3SIG).mean())


CASES = [(f, snr, m) for m in ("difference", "absolute") for f in (0.0, 0.05, 0.25, 0.4)
         for snr in (20.0, 0.0, -10.0)]
FAST = [(0.0, 20.0, "difference"), (0.05, 0.0, "absolute")]


@pytest.mark.parametrize("flatness,snr_db,model", FAST)
def test_nees_consistent_fast(flatness, snr_db, model):
    _check(_run(flatness, snr_db, model))


#: The paper's difference model where its estimator is not consistent (measured, seed 0, N = 500).
#: Before issue 14's fix 7 cases failed (mean position NEES 3.40-5.19): plain TWLS (Ho & Xu) is
#: efficient only at small noise. fuse_reports now polishes every TWLS fix by Gauss-Newton on eq. (49)
#: (the ML fix; TWLS is its start), which makes every 0 dB case consistent in the mean (3.01-3.06
#: position, 3.11-3.18 velocity). Left, real limits of the estimator (ML at low SNR), strict:
#: * (0, 0): planar formation, 1.6 % of velocity NEES beyond 3 sigma against the 1.5 % allowed
#:   (out-of-plane velocity q_n = (r_1 rdot_1 - p_a q_a - p_b q_b) / p_n is non-linear);
#: * -10 dB, every geometry: the 1-sigma region spans 10-20 % of the range; ML error above the CRLB
#:   (mean position NEES 3.76-4.75, 4.8-6.8 % beyond 3 sigma; a planar case has far outliers). No
#:   per-fix statistic found separates the overconfident fixes (a 1-sigma secant-curvature check did
#:   not: docs/fusion.md). The absolute model is consistent in all of these cases.
DIFFERENCE_LIMITS = {(0.0, 0.0), (0.0, -10.0), (0.05, -10.0), (0.25, -10.0), (0.4, -10.0)}


def _case(c):
    f, snr, m = c
    if m == "difference" and (f, snr) in DIFFERENCE_LIMITS:
        return pytest.param(*c, marks=pytest.mark.xfail(strict=True, reason=(
            "issue 14: a real limit of the difference (paper) model's ML fix at low SNR (see DIFFERENCE_LIMITS)")))
    return pytest.param(*c)


@pytest.mark.slow
@pytest.mark.parametrize("flatness,snr_db,model", [_case(c) for c in CASES if c not in FAST])
def test_nees_consistent(flatness, snr_db, model):
    """planar (0), near-planar (0.05, 0.25) and 3-D (0.4) formations, 3 SNRs, both models."""
    _check(_run(flatness, snr_db, model))


# ----------------------------------------------------------------------------------------------
# mirror ambiguity: planar formation, obstacle 3 m out of the plane, 2 m prior
# ----------------------------------------------------------------------------------------------
S_MIRROR = np.array([35.0, 20.0, 103.0])


@pytest.mark.parametrize("model", ["difference", "absolute"])
def test_mirror_case_never_overconfident(model):
    """1000 draws: no ``ok`` fix beyond 4 claimed sigma (position NEES > F4SIG = 22.3; a wrong-side
    fix would be at ~1e4); an ``ambiguous`` fix's covariance covers its error (NEES <= F4SIG); the ambiguous fraction is reported and
    lies in (5 %, 95 %) (a 2 m prior against a 6 m mirror separation cannot always decide)."""
    rows = _run(0.0, 20.0, model, n=1000, s=S_MIRROR, seed=5)
    ok = np.array([r[1] for r in rows if r[0] == "ok"])
    amb = np.array([r[1] for r in rows if r[0] == "ambiguous"])
    assert len(ok) + len(amb) == 1000
    assert np.all(ok <= F4SIG), np.sort(ok)[-5:]
    assert np.all(amb <= F4SIG)
    assert 0.05 < len(amb) / 1000 < 0.95, len(amb)


@pytest.mark.parametrize("model", ["difference", "absolute"])
def test_no_prior_planar_fix_is_ambiguous_and_covers_both(model):
    u, ud = formation(0.0)
    rng = np.random.default_rng(2)
    est, diag = fuse_reports(reports(u, ud, S_MIRROR, SD_TRUE, 20.0, rng), None, model=model)
    assert est.status == "ambiguous"
    assert 0.2 < diag.mirror_probability <= 0.5
    both = [np.concatenate([S_MIRROR, SD_TRUE]), reflect_state(np.concatenate([S_MIRROR, SD_TRUE]),
                                                               u.mean(0), ud.mean(0), [0, 0, 1.0])]
    for x in both:       # each hypothesis within the chi-square(6) 99.9 % point of the reported estimate
        e = x - est.state
        assert e @ np.linalg.solve(est.covariance, e) < chi2.ppf(0.999, 6)
    np.testing.assert_allclose(np.sort([diag.mirror_state[2], est.position_enu_m[2]]),
                               [100.0 - 3.0, 103.0], atol=0.05)


def test_near_planar_data_resolves_the_mirror():
    """+-1 m altitude scatter (flatness 0.05) at 20 dB: the reflection does not fit the mm-level ranges."""
    u, ud = formation(0.05)
    rng = np.random.default_rng(4)
    est, diag = fuse_reports(reports(u, ud, S_MIRROR, SD_TRUE, 20.0, rng), None, model="absolute")
    assert est.status == "ok", (est.status, diag.reason)
    np.testing.assert_allclose(est.position_enu_m, S_MIRROR, atol=0.05)
    # the refined reflection either falls back onto the fix or is ruled out by the data
    assert (np.linalg.norm(diag.mirror_state[:3] - S_MIRROR) < 0.1 or diag.mirror_probability < 1e-3)


def test_mirror_helpers():
    x = np.array([1.0, 2.0, 5.0, 0.5, 0.0, 2.0])
    m = reflect_state(x, [0, 0, 3.0], [0, 0, 1.0], [0, 0, 1.0])
    np.testing.assert_allclose(m, [1.0, 2.0, 1.0, 0.5, 0.0, 0.0])
    np.testing.assert_allclose(reflect_state(m, [0, 0, 3.0], [0, 0, 1.0], [0, 0, 1.0]), x)
    assert mirror_probability(3.0, 3.0) == 0.5
    assert mirror_probability(0.0, 40.0) < 1e-8
    d = np.array([0, 0, 6.0, 0, 0, 0])
    c = covering_covariance(np.eye(6) * 1e-4, d)
    assert d @ np.linalg.solve(c, d) < 1.0
