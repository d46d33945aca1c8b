"""Shared seeded geometries for the fusion consistency tests (not a test module)."""

from __future__ import annotations

import numpy as np

from companion.fusion.bench_models import (
    formation,  # noqa: F401 (the benchmark's geometry, shared)
)
from companion.fusion.sensing import per_uav_variances
from companion.records import ObstacleEstimate, RangeDopplerReport

#: Truth of the consistency cases: 180 m from the formation centre, 51 deg over its plane.
S_TRUE = np.array([60.0, 40.0, 240.0])
SD_TRUE = np.array([-5.0, 3.0, 0.0])
#: Prior (predicted track) of the cases: 2 m and 1 m/s per axis.
PRIOR_COV = np.diag([4.0] * 3 + [1.0] * 3)


def reports(u, ud, s, sd, snr_db, rng, t=0.0):
    """Noisy absolute reports at the sensing CRLB of ``snr_db``."""
    rv, vv = per_uav_variances(snr_db)
    d = s - u
    w = sd - ud
    r = np.linalg.norm(d, axis=1)
    rr = (d * w).sum(1) / r
    r = r + rng.normal(0.0, np.sqrt(rv), len(r))
    rr = rr + rng.normal(0.0, np.sqrt(vv), len(r))
    return [RangeDopplerReport(time_s=t, uav_id=i, range_m=float(r[i]), range_rate_mps=float(rr[i]),
                               range_var_m2=rv, range_rate_var_m2ps2=vv, snr_db=snr_db,
                               sensor_position_enu_m=u[i], sensor_velocity_enu_mps=ud[i]) for i in range(len(u))]


def consistent_prior(s, sd, rng, cov=PRIOR_COV):
    """A prior whose error is drawn from its own covariance (a consistent tracker's prediction)."""
    x = np.concatenate([s, sd]) + rng.multivariate_normal(np.zeros(6), cov)
    return ObstacleEstimate(time_s=0.0, position_enu_m=x[:3], velocity_enu_mps=x[3:], covariance=cov,
                            status="predicted")


def nees(est, s, sd):
    """``(position NEES, velocity NEES)`` of an estimate against the truth (3 dof each)."""
    e = est.state - np.concatenate([s, sd])
    c = est.covariance
    return float(e[:3] @ np.linalg.solve(c[:3, :3], e[:3])), float(e[3:] @ np.linalg.solve(c[3:, 3:], e[3:]))
