"""Statistics of the reproduction: 95 % intervals and paired tests (scipy.stats).

Every stochastic row of the table is a sample over seeds; these helpers turn it into
"estimate [lo, hi]" and, for paired designs (same seed, two variants), a p-value:

* :func:`mean_ci`: Student-t interval of a mean, ``mean +- t_{0.975, n-1} s / sqrt(n)``;
* :func:`median_ci`: distribution-free interval of a median from the order statistics
  (binomial(n, 1/2) ranks);
* :func:`proportion_ci`: Wilson score interval of a fraction;
* :func:`paired_test`: Wilcoxon signed-rank test of ``a - b`` (two-sided) with the paired t-test beside;
* :func:`sign_test`: two-sided exact binomial test of ``wins`` out of ``n`` non-tied pairs at 1/2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats as st

#: Confidence level of every interval in the reproduction.
CONFIDENCE: float = 0.95


@dataclass(frozen=True)
class Interval:
    """An estimate with its 95 % interval over ``n`` samples (same unit as the samples)."""

    value: float
    lo: float
    hi: float
    n: int

    def fmt(self, digits: int = 3, unit: str = "") -> str:
        u = f" {unit}" if unit else ""
        if not np.isfinite(self.value):
            return f"n/a (n={self.n})"
        return f"{self.value:.{digits}f} [{self.lo:.{digits}f}, {self.hi:.{digits}f}]{u} (n={self.n})"


def _finite(x) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64).ravel()
    return a[np.isfinite(a)]


def mean_ci(x, level: float = CONFIDENCE) -> Interval:
    """Mean of the finite samples ``x`` with its Student-t interval (``lo = hi = mean`` for n = 1)."""
    a = _finite(x)
    n = a.size
    if n == 0:
        return Interval(float("nan"), float("nan"), float("nan"), 0)
    m = float(a.mean())
    if n == 1:
        return Interval(m, m, m, 1)
    h = float(st.t.ppf(0.5 + level / 2, n - 1) * a.std(ddof=1) / np.sqrt(n))
    return Interval(m, m - h, m + h, n)


def median_ci(x, level: float = CONFIDENCE) -> Interval:
    """Median of ``x`` with the order-statistic interval ``[x_(j), x_(k)]``, ``j, k`` the binomial(n, 1/2)
    quantiles (coverage >= ``level`` for continuous samples; the full range for n < 6)."""
    a = np.sort(_finite(x))
    n = a.size
    if n == 0:
        return Interval(float("nan"), float("nan"), float("nan"), 0)
    lo_rank = int(st.binom.ppf((1 - level) / 2, n, 0.5))
    hi_rank = int(n - lo_rank - 1)
    lo_rank = max(lo_rank - 1, 0)
    hi_rank = min(max(hi_rank + 1, lo_rank), n - 1)
    return Interval(float(np.median(a)), float(a[lo_rank]), float(a[hi_rank]), n)


def proportion_ci(k: int, n: int, level: float = CONFIDENCE) -> Interval:
    """Fraction ``k / n`` with its Wilson score interval (in [0, 1])."""
    if n <= 0:
        return Interval(float("nan"), float("nan"), float("nan"), 0)
    z = float(st.norm.ppf(0.5 + level / 2))
    p = k / n
    den = 1 + z * z / n
    c = (p + z * z / (2 * n)) / den
    h = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return Interval(float(p), float(max(c - h, 0.0)), float(min(c + h, 1.0)), int(n))


@dataclass(frozen=True)
class PairedResult:
    """Paired comparison of ``a`` against ``b`` (same seeds / events)."""

    n: int                      #: pairs with both values finite
    median_diff: float          #: median of a - b
    mean_diff: Interval         #: mean of a - b with its t interval
    wins_b: int                 #: pairs with b < a (b better when smaller is better)
    p_wilcoxon: float           #: two-sided Wilcoxon signed-rank p-value (nan: n < 2 or all ties)
    p_t: float                  #: two-sided paired t-test p-value
    p_sign: float               #: two-sided exact sign test of wins_b among the non-tied pairs

    def fmt(self, unit: str = "m") -> str:
        return (f"mean diff {self.mean_diff.value:+.3f} [{self.mean_diff.lo:+.3f}, {self.mean_diff.hi:+.3f}] {unit}, "
                f"second better in {self.wins_b}/{self.n}, Wilcoxon p = {self.p_wilcoxon:.2g}, "
                f"sign p = {self.p_sign:.2g}")


def sign_test(wins: int, n: int) -> float:
    """Two-sided exact binomial p-value of ``wins`` successes in ``n`` trials at probability 1/2."""
    if n <= 0:
        return float("nan")
    return float(st.binomtest(int(wins), int(n), 0.5).pvalue)


def paired_test(a, b) -> PairedResult:
    """Paired comparison of samples ``a`` and ``b`` (equal length; pairs with a NaN are dropped)."""
    a = np.asarray(a, dtype=np.float64).ravel()
    b = np.asarray(b, dtype=np.float64).ravel()
    if a.shape != b.shape:
        raise ValueError(f"paired samples need equal length, got {a.size} and {b.size}")
    ok = np.isfinite(a) & np.isfinite(b)
    a, b = a[ok], b[ok]
    d = a - b
    n = int(d.size)
    nz = d[d != 0]
    p_w = p_t = float("nan")
    if nz.size >= 2:
        p_w = float(st.wilcoxon(a, b, zero_method="wilcox").pvalue)
    if n >= 2 and np.std(d) > 0:
        p_t = float(st.ttest_rel(a, b).pvalue)
    wins = int(np.sum(b < a))
    return PairedResult(n, float(np.median(d)) if n else float("nan"), mean_ci(d), wins, p_w, p_t,
                        sign_test(wins, int(nz.size)))


def power_law_fit(p, t, level: float = CONFIDENCE) -> tuple[Interval, float]:
    """Least-squares fit ``log t = log c + b log P``: the exponent ``b`` with its t interval and ``c``
    (``t`` in the caller's unit). Needs >= 3 finite positive points."""
    p = np.asarray(p, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    ok = np.isfinite(t) & (t > 0) & (p > 0)
    x, y = np.log(p[ok]), np.log(t[ok])
    n = x.size
    if n < 3:
        return Interval(float("nan"), float("nan"), float("nan"), int(n)), float("nan")
    res = st.linregress(x, y)
    h = float(st.t.ppf(0.5 + level / 2, n - 2) * res.stderr)
    return Interval(float(res.slope), float(res.slope - h), float(res.slope + h), int(n)), float(np.exp(res.intercept))
