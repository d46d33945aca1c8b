"""Cooperative obstacle sensing on the MUAV (paper Sections II-B/C, III-C/D, IV-B).

* :mod:`~companion.fusion.vft` - virtual following targets, eq. (10)-(12)
* :mod:`~companion.fusion.obstacle` - obstacle dynamics, eq. (17)-(18)
* :mod:`~companion.fusion.twls` - TWLS fusion, eq. (40)-(47) (Ho & Xu 2004), ML fallback
* :mod:`~companion.fusion.formation_crlb` - formation CRLB, eq. (48)-(57)
* :mod:`~companion.fusion.vfeo` - variable-formation enhanced estimation, eq. (58)-(59)
* :mod:`~companion.fusion.sensing` - per-UAV variances from the sensing CRLB
* :mod:`~companion.fusion.bench` - logic of ``scripts/bench_fusion.py``
"""

from companion.fusion.formation_crlb import crlb, eps_p, eps_v, fim, formation_bound, jacobian, q_matrix
from companion.fusion.obstacle import predict, predict_estimate
from companion.fusion.twls import fuse_reports, ml_fix, twls_arrays
from companion.fusion.vfeo import VfeoProblem, plan_formation, solve_fast, solve_paper
from companion.fusion.vft import formation_targets, uniform_angles, vft_positions

__all__ = ["crlb", "eps_p", "eps_v", "fim", "formation_bound", "jacobian", "q_matrix", "predict",
           "predict_estimate", "fuse_reports", "ml_fix", "twls_arrays", "VfeoProblem", "plan_formation",
           "solve_fast", "solve_paper", "formation_targets", "uniform_angles", "vft_positions"]
