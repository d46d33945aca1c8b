"""Pure parts of the reproduction: statistics, table kinds, the overhead model and the mesh byte counter."""

import numpy as np
import pytest

from companion.mesh import codec
from companion.mesh.traffic import TrafficCounter
from sitl.reproduce import overhead, stats
from sitl.reproduce.table import KINDS, Row, render


def test_sign_test_matches_the_previous_vfeo_measurement():
    # issue 17: VF better in 39 of 60 events, sign test p = 0.027
    assert stats.sign_test(39, 60) == pytest.approx(0.0273, abs=5e-4)


def test_mean_ci_covers_the_mean_at_the_stated_rate():
    rng = np.random.default_rng(7)
    cover = []
    for _ in range(400):
        iv = stats.mean_ci(rng.normal(2.0, 1.0, 12))
        cover.append(iv.lo <= 2.0 <= iv.hi)
    assert 0.92 <= np.mean(cover) <= 0.98


def test_median_and_proportion_intervals_bracket_their_estimate():
    x = np.random.default_rng(1).exponential(1.0, 40)
    m = stats.median_ci(x)
    assert m.lo <= m.value <= m.hi and m.n == 40
    p = stats.proportion_ci(39, 60)
    assert p.value == pytest.approx(0.65) and 0.52 < p.lo < p.value < p.hi < 0.77


def test_paired_test_detects_a_shift_and_not_noise():
    rng = np.random.default_rng(3)
    a = rng.normal(1.0, 0.3, 25)
    assert stats.paired_test(a + 0.2, a + rng.normal(0, 0.05, 25)).p_wilcoxon < 1e-3
    r = stats.paired_test(a, a + rng.normal(0, 0.05, 25))
    assert r.p_wilcoxon > 0.01 and r.n == 25


def test_power_law_fit_recovers_the_exponent():
    p = np.array([5, 10, 20, 40])
    b, c = stats.power_law_fit(p, 3e-4 * p**2.0 * (1 + 0.01 * np.array([1, -1, 1, -1])))
    assert b.lo <= 2.0 <= b.hi and b.hi - b.lo < 0.2 and c == pytest.approx(3e-4, rel=0.1)


def test_row_kind_is_checked():
    assert len(KINDS) == 5
    with pytest.raises(ValueError):
        Row("q", "p", "o", "roughly", "w")
    assert "| q | p | o | reproduced | w |" in render([Row("q", "p", "o", "reproduced", "w")])


def test_overhead_is_linear_in_p_and_matches_the_codec():
    rows = overhead.overhead_rows((5, 10, 20))
    rb = overhead.report_bytes()
    assert [r.reports_b for r in rows] == [4 * rb, 9 * rb, 19 * rb]
    d = np.diff([r.total_b for r in rows]) / np.diff([r.p for r in rows])
    assert d[0] == pytest.approx(d[1])          # linear in P
    assert overhead.report_bytes(model="absolute") == rb
    with pytest.raises(ValueError):
        overhead.report_bytes(model="other")


def test_traffic_counter_counts_encoded_bytes():
    tc = TrafficCounter()
    data = codec.encode(codec.TickMsg(3, 3.0, 1))
    tc.add("sent", codec.read_header(data).inbox_kind, len(data))
    tc.add("sent", "tick", len(data))
    d = tc.as_dict()
    assert d["sent"]["tick"] == {"messages": 2, "bytes": 2 * len(data)} and d["received"] == {}


def test_compare_to_shipped_judges_weights_not_the_file_digest(tmp_path):
    import torch

    from companion.awpf.policy import MANIFEST_PATH, read_manifest
    from sitl.reproduce.awpf import compare_to_shipped

    shipped = MANIFEST_PATH.parent / read_manifest()["policies"]["paper"]["file"]
    blob = torch.load(shipped, map_location="cpu", weights_only=True)
    blob["meta"]["wall_s"] = 1.0                      # another run's wall time: another file digest
    same = tmp_path / "same.pt"
    torch.save(blob, same)
    r = compare_to_shipped(same)
    assert r["weights_equal"] and not r["file_sha256_equal"] and r["max_abs_diff"] == 0.0 and not r["meta_diff"]
    k = next(k for k, v in blob["state_dict"].items() if v.is_floating_point() and v.numel())
    blob["state_dict"][k] = blob["state_dict"][k] + 1e-6
    other = tmp_path / "other.pt"
    torch.save(blob, other)
    r = compare_to_shipped(other)
    assert not r["weights_equal"] and 0 < r["max_abs_diff"] < 1e-5


def test_statistics_tables_report_both_paired_comparisons():
    from sitl.reproduce.awpf import PolicyComparison
    from sitl.reproduce.runs import VfeoMonteCarlo
    from sitl.reproduce.table import statistics_md

    rng = np.random.default_rng(3)
    a = rng.uniform(0.5, 1.0, 10)
    cmp_ = PolicyComparison(tuple(range(10)), 100.0, {"awpf": a, "fwpf-d": a + 0.5})
    cmp_.paired["fwpf-d"] = stats.paired_test(cmp_.errors_m["fwpf-d"], a)
    mc = VfeoMonteCarlo("20 dB", tuple(range(20)), 0.5, vf_err_m=list(rng.uniform(0, 0.4, 40)),
                        ff_err_m=list(rng.uniform(0.6, 1.0, 40)), vf_rms_m=list(rng.uniform(0, 0.4, 20)),
                        ff_rms_m=list(rng.uniform(0.6, 1.0, 20)))
    md = statistics_md(cmp_, {"20 dB": mc})
    assert "| FWPF-d-S |" in md and "10/10" in md and "40/40" in md and "20/20" in md
    assert "training seeds is not covered" in md and "scenario seed" in md
    assert statistics_md(None, {}) == ""
