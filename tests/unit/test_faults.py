"""Link impairment core (companion/faults.py): validation, determinism, statistics."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

from companion.faults import (
    Delivery,
    FaultKind,
    GilbertElliott,
    LinkChannel,
    LinkImpairment,
    gilbert_elliott_loss_rate,
    gilbert_elliott_loss_rate_variance,
    parse_link_impairments,
    simulate_link,
)

N = 20_000
DT_S = 0.01


def _packets(n: int = N, dt_s: float = DT_S, size: int = 16):
    """n packets, one every dt_s, payload = seq (8 bytes) padded to size bytes."""
    return [(i * dt_s, i.to_bytes(8, "little") + bytes(size - 8)) for i in range(n)]


def _kinds(events, kind):
    return [e for e in events if e.kind == kind]


# ----------------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(loss_prob=float("nan")), "loss_prob"),
        (dict(loss_prob=1.5), "loss_prob"),
        (dict(loss_prob=-0.1), "loss_prob"),
        (dict(loss_prob=True), "loss_prob"),
        (dict(duplicate_prob=2.0), "duplicate_prob"),
        (dict(reorder_prob=float("nan")), "reorder_prob"),
        (dict(corrupt_prob=-1e-9), "corrupt_prob"),
        (dict(delay_s=-0.1), "delay_s"),
        (dict(delay_s=float("inf")), "delay_s"),
        (dict(jitter_s=float("nan")), "jitter_s"),
        (dict(reorder_depth=0), "reorder_depth"),
        (dict(reorder_depth=1.5), "reorder_depth"),
        (dict(corrupt_bytes=0), "corrupt_bytes"),
        (dict(bandwidth_bytes_per_s=0.0), "bandwidth_bytes_per_s"),
        (dict(bandwidth_bytes_per_s=float("nan")), "bandwidth_bytes_per_s"),
        (dict(queue_limit_bytes=1000), "queue_limit_bytes"),
        (dict(bandwidth_bytes_per_s=1e3, queue_limit_bytes=0), "queue_limit_bytes"),
        (dict(blackout_windows_s=[(3.0, 2.0)]), "blackout_windows_s[0]"),
        (dict(blackout_windows_s=[(1.0, 1.0)]), "blackout_windows_s[0]"),
        (dict(blackout_windows_s=[(5.0, 6.0), (1.0, 2.0)]), "blackout_windows_s[1]"),
        (dict(blackout_windows_s=[(1.0, 3.0), (2.0, 4.0)]), "blackout_windows_s[1]"),
        (dict(blackout_windows_s=[(-1.0, 3.0)]), "blackout_windows_s[0].start_s"),
        (dict(blackout_windows_s=[(1.0, float("nan"))]), "blackout_windows_s[0].end_s"),
        (dict(blackout_windows_s=[(1.0, 2.0, 3.0)]), "blackout_windows_s[0]"),
        (dict(gilbert_elliott=dict(p_good_to_bad=1.2, p_bad_to_good=0.5)), "gilbert_elliott.p_good_to_bad"),
        (dict(gilbert_elliott=dict(p_good_to_bad=0.0, p_bad_to_good=0.0)), "p_bad_to_good"),
        (dict(gilbert_elliott=dict(p_good_to_bad=0.1, p_bad_to_good=0.5, loss_in_bad=float("nan"))),
         "gilbert_elliott.loss_in_bad"),
    ],
)
def test_invalid_config_raises_value_error_naming_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field.replace("[", r"\[").replace("]", r"\]")):
        LinkImpairment(**kwargs)


def test_from_dict_rejects_unknown_keys_and_names_the_table():
    with pytest.raises(ValueError, match=r"links\.mavlink: unknown key\(s\) \['los_prob'\]"):
        LinkImpairment.from_dict({"los_prob": 0.1}, "links.mavlink")
    with pytest.raises(ValueError, match=r"links\.mavlink\.gilbert_elliott: unknown key"):
        LinkImpairment.from_dict({"gilbert_elliott": {"p_good_to_bad": 0.1, "p_bad_to_good": 0.5, "x": 1}},
                                 "links.mavlink")
    with pytest.raises(ValueError, match=r"missing required key 'p_bad_to_good'"):
        LinkImpairment.from_dict({"gilbert_elliott": {"p_good_to_bad": 0.1}})
    with pytest.raises(ValueError, match=r"links\.zenoh\.reports: loss_prob"):
        parse_link_impairments({"zenoh": {"reports": {"loss_prob": 3}}})


def test_scenario_toml_declares_per_link_impairments():
    text = """
    [links.mavlink]
    loss_prob = 0.2
    delay_s = 0.01
    blackout_windows_s = [[10.0, 12.0]]

    [links.zenoh.reports]
    loss_prob = 0.3
    jitter_s = 0.005
    bandwidth_bytes_per_s = 50000
    queue_limit_bytes = 20000

    [links.zenoh.vfts.gilbert_elliott]
    p_good_to_bad = 0.05
    p_bad_to_good = 0.25
    """
    links = parse_link_impairments(tomllib.loads(text)["links"])
    assert set(links) == {"mavlink", "zenoh.reports", "zenoh.vfts"}
    assert links["mavlink"] == LinkImpairment(loss_prob=0.2, delay_s=0.01, blackout_windows_s=((10.0, 12.0),))
    assert links["zenoh.reports"].bandwidth_bytes_per_s == 50000.0
    assert links["zenoh.reports"].queue_limit_bytes == 20000
    assert links["zenoh.vfts"].gilbert_elliott == GilbertElliott(0.05, 0.25, 0.0, 1.0)
    assert hash(links["mavlink"]) == hash(LinkImpairment.from_dict({"loss_prob": 0.2, "delay_s": 0.01,
                                                                     "blackout_windows_s": [[10, 12]]}))


def test_times_must_be_non_decreasing(rng):
    ch = LinkChannel(LinkImpairment(), rng, "mavlink")
    ch.submit(1.0, b"a")
    with pytest.raises(ValueError, match="time_s must be non-decreasing"):
        ch.submit(0.5, b"b")
    ch.poll(2.0)
    with pytest.raises(ValueError, match="now_s must be non-decreasing"):
        ch.poll(1.5)
    with pytest.raises(ValueError, match="time_s must be a number"):
        ch.submit(None, b"c")
    with pytest.raises(ValueError, match="payload must be bytes"):
        ch.submit(3.0, "text")


# ----------------------------------------------------------------------------- analytic


def test_gilbert_elliott_loss_rate_closed_form():
    # pi_bad = 0.05 / 0.30 = 1/6
    assert gilbert_elliott_loss_rate(0.05, 0.25, 0.0, 1.0) == pytest.approx(1.0 / 6.0, rel=1e-12)
    assert gilbert_elliott_loss_rate(0.05, 0.25, 0.1, 0.7) == pytest.approx(5 / 6 * 0.1 + 1 / 6 * 0.7, rel=1e-12)
    assert gilbert_elliott_loss_rate(1.0, 0.0, 0.0, 0.4) == pytest.approx(0.4)  # absorbing bad state
    assert gilbert_elliott_loss_rate(0.3, 0.3, 0.2, 0.2) == pytest.approx(0.2)  # state-independent loss
    # equal-loss states: the Markov correlation term vanishes -> Bernoulli variance
    assert gilbert_elliott_loss_rate_variance(0.1, 0.2, 0.3, 0.3, 100) == pytest.approx(0.3 * 0.7 / 100)
    with pytest.raises(ValueError, match="stationary"):
        gilbert_elliott_loss_rate(0.0, 0.0, 0.0, 1.0)
    with pytest.raises(ValueError, match="loss_in_bad"):
        gilbert_elliott_loss_rate(0.1, 0.1, 0.0, float("nan"))


# ----------------------------------------------------------------------------- behaviour

FULL = LinkImpairment(
    loss_prob=0.05,
    gilbert_elliott=GilbertElliott(0.02, 0.3, 0.0, 0.8),
    delay_s=0.02,
    jitter_s=0.03,
    duplicate_prob=0.05,
    reorder_prob=0.05,
    reorder_depth=2,
    corrupt_prob=0.05,
    corrupt_bytes=3,
    bandwidth_bytes_per_s=1000.0,
    queue_limit_bytes=600,
    blackout_windows_s=((3.0, 4.0), (7.5, 8.0)),
)


def test_same_seed_same_deliveries_and_events():
    pk = _packets(2000)
    a = simulate_link(FULL, pk, np.random.default_rng(7), "zenoh.reports")
    b = simulate_link(FULL, pk, np.random.default_rng(7), "zenoh.reports")
    c = simulate_link(FULL, pk, np.random.default_rng(8), "zenoh.reports")
    assert a == b
    assert a != c
    # every fault kind fired in this run
    assert {e.kind for e in a[1]} == set(FaultKind)
    assert all(e.link == "zenoh.reports" for e in a[1])
    times = [d.deliver_time_s for d in a[0]]
    assert times == sorted(times)


def test_perfect_link_passes_everything_unchanged(rng):
    pk = _packets(500)
    out, ev = simulate_link(LinkImpairment(), pk, rng)
    assert LinkImpairment().is_perfect and not FULL.is_perfect
    assert ev == []
    assert [(d.deliver_time_s, d.payload) for d in out] == pk


def test_poll_releases_only_due_deliveries(rng):
    ch = LinkChannel(LinkImpairment(delay_s=0.5), rng, "mavlink")
    ch.submit(0.0, b"a")
    ch.submit(0.2, b"b")
    assert ch.poll(0.4) == []
    assert [d.payload for d in ch.poll(0.5)] == [b"a"]
    assert ch.in_flight == 1
    (d,) = ch.poll(10.0)
    assert (d.deliver_time_s, d.payload, d.seq, d.sent_time_s) == (pytest.approx(0.7), b"b", 1, 0.2)
    assert ch.poll(11.0) == [] and ch.in_flight == 0


def test_random_loss_rate_within_3_sigma(rng):
    p = 0.3
    out, ev = simulate_link(LinkImpairment(loss_prob=p), _packets(), rng)
    lost = N - len(out)
    assert lost == len(_kinds(ev, FaultKind.LOSS)) == len(ev)
    assert abs(lost / N - p) < 3.0 * math.sqrt(p * (1 - p) / N)


def _loss_runs(lost_mask):
    """Lengths of the runs of consecutive lost packets."""
    runs, n = [], 0
    for x in lost_mask:
        if x:
            n += 1
        elif n:
            runs.append(n)
            n = 0
    if n:
        runs.append(n)
    return np.array(runs)


def test_gilbert_loss_rate_and_mean_burst_length_match_analytic(rng):
    # classic Gilbert channel: loss iff bad state -> bursts are bad-state sojourns, mean 1 / p_bg
    p_gb, p_bg = 0.05, 0.25
    imp = LinkImpairment(gilbert_elliott=GilbertElliott(p_gb, p_bg, 0.0, 1.0))
    out, ev = simulate_link(imp, _packets(), rng)
    lost = np.ones(N, bool)
    lost[[d.seq for d in out]] = False
    assert int(lost.sum()) == len(_kinds(ev, FaultKind.BURST_LOSS))
    rate = gilbert_elliott_loss_rate(p_gb, p_bg, 0.0, 1.0)
    sigma = math.sqrt(gilbert_elliott_loss_rate_variance(p_gb, p_bg, 0.0, 1.0, N))
    assert abs(lost.mean() - rate) < 3.0 * sigma
    runs = _loss_runs(lost)
    mean_burst = 1.0 / p_bg
    sigma_burst = math.sqrt((1 - p_bg) / p_bg**2 / len(runs))  # geometric sojourn
    assert abs(runs.mean() - mean_burst) < 3.0 * sigma_burst
    assert runs.mean() > 2.0  # genuinely bursty (independent loss at this rate: ~1.2)


def test_gilbert_elliott_general_loss_rate_matches_analytic(rng):
    ge = GilbertElliott(0.02, 0.1, loss_in_good=0.02, loss_in_bad=0.6)
    out, _ = simulate_link(LinkImpairment(gilbert_elliott=ge), _packets(), rng)
    rate = 1.0 - len(out) / N
    sigma = math.sqrt(gilbert_elliott_loss_rate_variance(0.02, 0.1, 0.02, 0.6, N))
    assert abs(rate - ge.loss_rate) < 3.0 * sigma


def test_delay_and_jitter_bounds(rng):
    delay, jitter = 0.05, 0.02
    out, ev = simulate_link(LinkImpairment(delay_s=delay, jitter_s=jitter), _packets(5000), rng)
    assert ev == [] and len(out) == 5000
    lat = np.array([d.deliver_time_s - d.sent_time_s for d in out])
    assert lat.min() >= delay - 1e-12 and lat.max() <= delay + jitter + 1e-12
    # uniform jitter: mean mid-band within 3 sigma, and both ends reached
    assert abs(lat.mean() - (delay + jitter / 2)) < 3 * jitter / math.sqrt(12 * 5000)
    assert lat.min() < delay + 0.01 * jitter and lat.max() > delay + 0.99 * jitter


def test_duplicate_count_within_3_sigma(rng):
    p = 0.1
    pk = _packets()
    out, ev = simulate_link(LinkImpairment(duplicate_prob=p, delay_s=0.01), pk, rng)
    dups = [d for d in out if d.duplicate]
    assert len(out) == N + len(dups)
    assert len(dups) == len(_kinds(ev, FaultKind.DUPLICATE)) == len(ev)
    assert abs(len(dups) / N - p) < 3.0 * math.sqrt(p * (1 - p) / N)
    sent = dict((i, p_) for i, (_, p_) in enumerate(pk))
    assert all(d.payload == sent[d.seq] for d in dups)
    assert sorted(d.seq for d in out if not d.duplicate) == list(range(N))


def test_reordering_count_and_depth(rng):
    p, depth = 0.05, 3
    out, ev = simulate_link(LinkImpairment(reorder_prob=p, reorder_depth=depth, delay_s=0.005), _packets(), rng)
    assert len(out) == N
    held = {e.seq for e in _kinds(ev, FaultKind.REORDER)}
    assert len(held) == len(ev)
    assert abs(len(held) / N - p) < 3.0 * math.sqrt(p * (1 - p) / N)
    # overtakes[s] = packets with a larger seq delivered before s
    order = [d.seq for d in out]
    pos = np.empty(N, int)
    pos[order] = np.arange(N)
    overtakes = {s: int(np.sum(pos[s + 1:] < pos[s])) for s in held}
    non_held = [s for s in order if s not in held]
    assert non_held == sorted(non_held)  # only held packets change the order
    body = [s for s in held if s < N - 100]
    assert body and all(overtakes[s] == depth for s in body)


def test_corruption_changes_bytes_not_length(rng):
    p, k = 0.2, 2
    gen = np.random.default_rng(1)
    pk = [(i * DT_S, gen.integers(0, 256, size=int(gen.integers(1, 65)), dtype=np.uint8).tobytes())
          for i in range(5000)]
    out, ev = simulate_link(LinkImpairment(corrupt_prob=p, corrupt_bytes=k), pk, rng)
    corrupted = {e.seq for e in _kinds(ev, FaultKind.CORRUPT)}
    assert len(out) == len(pk) and len(corrupted) == len(ev)
    assert abs(len(corrupted) / len(pk) - p) < 3.0 * math.sqrt(p * (1 - p) / len(pk))
    for d in out:
        sent = pk[d.seq][1]
        assert len(d.payload) == len(sent)
        n_diff = sum(a != b for a, b in zip(d.payload, sent))
        assert n_diff == (min(k, len(sent)) if d.seq in corrupted else 0)


def test_bandwidth_cap_never_exceeded_over_any_1s_window(rng):
    cap, size = 10_000.0, 200
    # offered 20 kB/s for 20 s into a 10 kB/s link with a 5 kB queue
    imp = LinkImpairment(bandwidth_bytes_per_s=cap, queue_limit_bytes=5000, delay_s=0.01)
    out, ev = simulate_link(imp, _packets(2000, 0.01, size), rng)
    t = np.array([d.deliver_time_s for d in out])
    b = np.array([len(d.payload) for d in out], float)
    cum = np.concatenate([[0.0], np.cumsum(b)])
    # every 1 s window [t_i, t_i + 1) starting at a delivery is the worst case
    end = np.searchsorted(t, t + 1.0, side="left")
    window_bytes = cum[end] - cum[np.arange(len(t))]
    assert window_bytes.max() <= cap * 1.0 + size
    # the cap is active: drops happened and the link ran at (almost) the cap
    assert len(_kinds(ev, FaultKind.QUEUE_OVERFLOW)) > 0
    assert window_bytes.max() >= 0.95 * cap
    # the queue never held more than its limit: queueing delay <= limit / cap + one packet time
    lat = np.array([d.deliver_time_s - d.sent_time_s for d in out]) - 0.01
    assert lat.max() <= 5000 / cap + size / cap + 1e-9


def test_blackout_windows_drop_everything_inside_and_nothing_outside(rng):
    windows = ((2.0, 3.0), (5.5, 7.0))
    delay = 0.1
    imp = LinkImpairment(delay_s=delay, blackout_windows_s=windows)
    pk = _packets(1000)
    out, ev = simulate_link(imp, pk, rng)

    def inside(x):
        return any(a <= x < b for a, b in windows)

    expected = [i for i, (t, _) in enumerate(pk) if not inside(t) and not inside(t + delay)]
    assert [d.seq for d in out] == expected
    assert not any(inside(d.deliver_time_s) for d in out)
    assert len(_kinds(ev, FaultKind.BLACKOUT)) == len(ev) == len(pk) - len(expected)
    assert len(expected) < len(pk) - 200  # the windows did cover packets


def test_enabling_one_mechanism_keeps_the_others_pattern():
    pk = _packets(3000)
    a, _ = simulate_link(LinkImpairment(loss_prob=0.2), pk, np.random.default_rng(3))
    b, _ = simulate_link(LinkImpairment(loss_prob=0.2, duplicate_prob=0.3, corrupt_prob=0.3), pk,
                         np.random.default_rng(3))
    assert [d.seq for d in a] == sorted({d.seq for d in b})


def test_drain_events_returns_only_new_events(rng):
    ch = LinkChannel(LinkImpairment(loss_prob=1.0), rng, "zenoh.vfts")
    ch.submit(0.0, b"x")
    first = ch.drain_events()
    assert [(e.kind, e.seq, e.link) for e in first] == [(FaultKind.LOSS, 0, "zenoh.vfts")]
    assert ch.drain_events() == []
    assert first[0].as_dict() == {"time_s": 0.0, "link": "zenoh.vfts", "kind": "loss", "seq": 0,
                                  "detail": "random loss p=1"}
    ch.submit(1.0, b"y")
    assert [e.seq for e in ch.drain_events()] == [1]
    assert isinstance(Delivery(0.0, b"", 0, 0.0), Delivery)


def test_next_due_is_the_earliest_arrival_or_held_timeout(rng):
    ch = LinkChannel(LinkImpairment(delay_s=0.5, reorder_prob=1.0, reorder_depth=5, reorder_timeout_s=2.0), rng, "x")
    assert ch.next_due_s() is None
    ch.submit(0.0, b"a")                      # held (reorder_prob 1): due at its timeout 0.5 + 2.0
    assert ch.next_due_s() == pytest.approx(2.5)
    ch2 = LinkChannel(LinkImpairment(delay_s=0.5), rng, "y")
    ch2.submit(0.1, b"a")
    ch2.submit(0.3, b"b")
    assert ch2.next_due_s() == pytest.approx(0.6)
    assert ch2.poll(ch2.next_due_s())[0].payload == b"a" and ch2.next_due_s() == pytest.approx(0.8)
