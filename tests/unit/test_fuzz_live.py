"""Pure parts of the live fuzz with a liveness probe (sitl/fuzz_live.py, sitl/mission/fuzz_probe.py) and
of the signing benchmark's statistics (sitl/mission/bench_signing.py), issue 13."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl import clock as lsclock
from sitl.fuzz_live import LOCKSTEP_CLASSES, LivenessProbe, lockstep_frames, probe_summary
from sitl.mission.bench_signing import bootstrap_median_ci, paired_log_t_ci, record_digest
from sitl.mission.fuzz_probe import round_trip_summary

KEY = bytes(range(32))


def test_lockstep_frames_never_carry_a_new_authenticated_grant():
    """Every case is refused by an authenticated participant, or is a replay of seq <= the hint."""
    frames = lockstep_frames(np.random.default_rng(5), 4000, KEY, seq_hint=1)
    kinds = {k for k, _ in frames}
    assert kinds == set(LOCKSTEP_CLASSES)
    for kind, d in frames:
        msg = lsclock.decode(d, KEY)
        if kind == "replay":
            assert isinstance(msg, lsclock.Grant) and msg.seq <= 1
        elif kind == "done":
            assert not isinstance(msg, lsclock.Grant)
        else:
            assert msg is None, (kind, d)
    # and a tracker that has run seq 2 steps none of them
    tr = lsclock.GrantTracker(monotonic=True)
    tr.accept(lsclock.Grant(2, 1))
    ran = sum(tr.accept(m) or 0 for m in (lsclock.decode(d, KEY) for _, d in frames) if isinstance(m, lsclock.Grant))
    assert ran == 0 and tr.replays > 0


def test_probe_summary_counts_slow_and_unanswered_as_stalls():
    s = probe_summary([0.001, 0.002, 0.150, 0.050], unanswered=2)
    assert s["asked"] == 6 and s["answered"] == 4 and s["stalls"] == 3
    assert s["max_ms"] == pytest.approx(150.0) and s["median_ms"] == pytest.approx(26.0)
    assert math.isnan(probe_summary([], 0)["max_ms"])


def test_liveness_probe_splits_its_log_by_time():
    calls = iter([True, False, True] + [True] * 1000)
    p = LivenessProbe(lambda timeout_s: next(calls), period_s=0.0)
    p.log = [(1.0, 0.01), (2.0, None), (3.0, 0.2)]
    assert p.summary(0.0, 2.5) == probe_summary([0.01], 1)
    assert p.summary(2.5)["stalls"] == 1


def test_round_trip_summary():
    s = round_trip_summary([0.01, 0.2, 0.05], [0.1, 0.3])
    assert s["cycles"] == 3 and s["stalls"] == 1 and s["tick_gap_max_ms"] == pytest.approx(300.0)


def test_bootstrap_and_paired_t_intervals_cover_the_ratio():
    r = [1.01, 0.99, 1.02, 0.98, 1.00, 1.03]
    lo, hi = bootstrap_median_ci(r)
    assert lo <= np.median(r) <= hi and lo >= 0.98 and hi <= 1.03
    assert bootstrap_median_ci(r) == (lo, hi)                    # fixed seed
    g, glo, ghi = paired_log_t_ci(r)
    assert glo < g < ghi and g == pytest.approx(math.exp(np.mean(np.log(r))))
    with pytest.raises(ValueError):
        paired_log_t_ci([1.0])


def test_record_digest_sees_every_array(tmp_path):
    for name, extra in (("a", 0.0), ("b", 0.0), ("c", 1e-12)):
        (tmp_path / name).mkdir()
        np.savez(tmp_path / name / "mission.npz", x=np.arange(4.0) + extra, y=np.zeros((2, 3), np.float32))
    assert record_digest(tmp_path / "a") == record_digest(tmp_path / "b") != record_digest(tmp_path / "c")
