"""sitl.gust_probe.seen_state: the companion's telemetry model of the gust probe (issue 15, session 9)."""

import numpy as np

from sitl.gust_probe import seen_state

DT = 1.0 / 120.0


def _history(n=240):
    t = [k * DT for k in range(n)]
    p = [np.array([25.0 * s, 0.0, 100.0 + np.sin(s)]) for s in t]
    v = [np.array([25.0, 0.0, np.cos(s)]) for s in t]
    return t, p, v


def test_no_grid_no_delay_is_the_truth_now():
    t, p, v = _history()
    u, w = seen_state(t, p, v, t[100], 0.0, 0.0, None)
    assert np.array_equal(u, p[100]) and np.array_equal(w, v[100])


def test_fix_grid_dead_reckons_the_last_fix():
    t, p, v = _history()
    now = t[150]                          # 1.25 s: the last 5 Hz fix is at 1.2 s (step 144)
    u, w = seen_state(t, p, v, now, 5.0, 0.0, None)
    assert np.array_equal(w, v[144])
    np.testing.assert_allclose(u, p[144] + v[144] * (now - t[144]), rtol=0, atol=1e-12)
    # the vertical estimate lags a climbing-rate change: it differs from the truth by more than 1 mm
    assert abs(u[2] - p[150][2]) > 1e-3


def test_delay_moves_the_fix_back_and_noise_adds():
    t, p, v = _history()
    now = t[150]
    u0, w0 = seen_state(t, p, v, now, 5.0, 0.1, None)   # 1.15 s seen -> fix at 1.0 s (step 120)
    assert np.array_equal(w0, v[120])
    n = np.array([0.5, -0.5, 1.0])
    u1, _ = seen_state(t, p, v, now, 5.0, 0.1, n)
    np.testing.assert_allclose(u1 - u0, n, rtol=0, atol=1e-12)
