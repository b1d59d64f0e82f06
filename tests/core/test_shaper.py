"""Claims about the link-emulator core (netem.shaper) and its configuration (netem.config)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from netem.config import ConfigError, load_link_config, parse_flag, parse_flags, parse_link_config, tc_command
from netem.shaper import CHANNELS, ChannelShaper, Link, LinkConfig, ShapeConfig


def delays_of(shaper: ChannelShaper, offer_times: list[float]) -> np.ndarray:
    """Stream message k at offer_times[k], then drain; due - offer time per message (NaN if not delivered)."""
    out = np.full(len(offer_times), np.nan)
    timed = []
    for k, t in enumerate(offer_times):
        shaper.offer(t, k)
        timed += shaper.pop_due_timed(t)
    for due, k in timed + shaper.pop_due_timed(math.inf):
        out[k] = due - offer_times[k]
    return out


def delivered_once_mask(cfg: ShapeConfig, n: int, seed: int = 1) -> np.ndarray:
    shaper = ChannelShaper(cfg, seed)
    got = np.zeros(n, dtype=bool)
    for k in range(n):
        shaper.offer(float(k), k)
        for j in shaper.pop_due(float(k)):
            got[j] = True
    return got


# ---------------------------------------------------------------- constant delay


def test_constant_60_s_delay_is_exact_for_1khz_traffic_over_120_s_and_holds_exactly_delay_times_rate():
    delay_s, rate_hz, n = 60.0, 1000, 120_000
    shaper = ChannelShaper(ShapeConfig(delay_s=delay_s), seed=0)
    late = wrong_time = 0
    held_after_warmup = set()
    for k in range(n):
        t = k * 0.001  # the simulator's lock-step clock
        for due, j in shaper.pop_due_timed(t):
            wrong_time += due != j * 0.001 + delay_s  # due time is exactly offer time + delay
            late += k != j + int(delay_s * rate_hz)  # and it comes out on exactly that tick
        shaper.offer(t, k)
        if k >= delay_s * rate_hz:
            held_after_warmup.add(len(shaper))
    assert wrong_time == 0 and late == 0
    assert held_after_warmup == {int(delay_s * rate_hz)}  # memory == delay × rate, no more
    s = shaper.stats
    assert s.max_held == 60_000 and s.delivered == n - 60_000 and s.held == 60_000
    assert s.lost == s.duplicated == s.reordered == s.overflow == 0


def test_zero_delay_delivers_on_the_same_tick():
    shaper = ChannelShaper(ShapeConfig(), seed=0)
    shaper.offer(1.5, b"x")
    assert shaper.next_due_time() == 1.5
    assert shaper.pop_due(1.5) == [b"x"] and len(shaper) == 0 and shaper.next_due_time() is None


def test_nothing_is_delivered_before_its_due_time():
    shaper = ChannelShaper(ShapeConfig(delay_s=15.0), seed=0)
    shaper.offer(0.0, "a")
    assert shaper.pop_due(14.999) == [] and shaper.next_due_time() == 15.0
    assert shaper.pop_due(15.0) == ["a"]


def test_default_queue_limit_leaves_room_for_a_60_s_pipe_at_1khz():
    assert ShapeConfig(delay_s=60.0).effective_queue_limit >= 2 * 60_000
    assert ShapeConfig().effective_queue_limit == 2000  # 2 × 1 kHz × (0 + 1 s)
    assert ShapeConfig(expected_rate_hz=10.0).effective_queue_limit == 1000  # netem's default is the floor
    assert ShapeConfig(queue_limit=7).effective_queue_limit == 7


# ---------------------------------------------------------------- jitter


@pytest.mark.parametrize("kind, std_factor", [("uniform", 1 / math.sqrt(3)), ("normal", 1.0)])
def test_jitter_has_the_configured_mean_and_std(kind, std_factor):
    n, jitter_s = 20_000, 0.005
    cfg = ShapeConfig(delay_s=15.0, jitter=kind, jitter_s=jitter_s, allow_reorder_by_jitter=True)
    d = delays_of(ChannelShaper(cfg, seed=3), [float(k) for k in range(n)])
    std = jitter_s * std_factor
    assert abs(d.mean() - 15.0) < 4 * std / math.sqrt(n)
    assert abs(d.std() / std - 1.0) < 0.03
    if kind == "uniform":
        assert d.min() >= 15.0 - jitter_s and d.max() <= 15.0 + jitter_s


def test_pareto_jitter_has_mean_delay_and_a_heavy_upper_tail():
    n, jitter_s = 50_000, 0.01
    cfg = ShapeConfig(delay_s=15.0, jitter="pareto", jitter_s=jitter_s, allow_reorder_by_jitter=True)
    z = (delays_of(ChannelShaper(cfg, seed=4), [float(k) for k in range(n)]) - 15.0) / jitter_s
    assert abs(z.mean()) < 0.03  # mean 0 (std of the mean ≈ 1/√n = 0.0045)
    assert z.min() >= -0.5774  # bounded below at -(1.5 - 1)/(√3/2)
    assert abs(np.median(z) - (-0.2766)) < 0.02
    assert abs(np.quantile(z, 0.99) - 3.628) < 0.4  # a normal's p99 is 2.33
    assert z.max() > 8.0  # the tail a normal never reaches


def test_delivered_delay_is_never_below_zero():
    cfg = ShapeConfig(delay_s=0.001, jitter="normal", jitter_s=0.01, allow_reorder_by_jitter=True)
    d = delays_of(ChannelShaper(cfg, seed=5), [float(k) for k in range(5000)])
    assert d.min() == 0.0 and (d == 0.0).mean() > 0.3


def test_jitter_never_reorders_when_allow_reorder_by_jitter_is_false():
    base = dict(delay_s=15.0, jitter="normal", jitter_s=0.05)  # 50 ms jitter at 1 kHz: heavy overlap
    fifo = ChannelShaper(ShapeConfig(**base), seed=6)
    free = ChannelShaper(ShapeConfig(**base, allow_reorder_by_jitter=True), seed=6)
    for k in range(5000):
        fifo.offer(k * 0.001, k)
        free.offer(k * 0.001, k)
    fifo_order = fifo.pop_due(math.inf)
    free_order = free.pop_due(math.inf)
    assert fifo_order == list(range(5000))
    assert free_order != list(range(5000)) and sorted(free_order) == list(range(5000))  # control: jitter reorders


# ---------------------------------------------------------------- loss, duplicate, reorder


def test_independent_loss_rate_matches_the_probability():
    n, loss = 100_000, 0.05
    got = delivered_once_mask(ShapeConfig(loss=loss), n)
    assert abs((~got).mean() - loss) < 5 * math.sqrt(loss * (1 - loss) / n)


def test_correlated_loss_keeps_the_mean_and_has_the_configured_burstiness():
    n, loss, rho = 200_000, 0.05, 0.8
    lost = ~delivered_once_mask(ShapeConfig(loss=loss, loss_correlation=rho), n)
    x = lost.astype(float)
    assert abs(x.mean() - loss) < 0.006  # ≈ 4 σ with the (1+ρ)/(1-ρ) variance inflation
    lag1 = np.corrcoef(x[:-1], x[1:])[0, 1]
    assert abs(lag1 - rho) < 0.03
    starts = np.flatnonzero(np.diff(np.r_[0, lost.astype(int)]) == 1)
    mean_burst = lost.sum() / len(starts)
    assert abs(mean_burst - 1 / ((1 - rho) * (1 - loss))) < 0.5  # 5.26 messages


def test_duplicate_makes_a_second_copy_with_the_configured_probability():
    n, dup = 50_000, 0.1
    shaper = ChannelShaper(ShapeConfig(delay_s=0.5, duplicate=dup), seed=7)
    out = []
    for k in range(n):
        shaper.offer(k * 0.001, k)
        out += shaper.pop_due(k * 0.001)
    out += shaper.pop_due(math.inf)
    counts = np.bincount(out, minlength=n)
    s = shaper.stats
    assert set(np.unique(counts)) == {1, 2}
    assert s.duplicated == int((counts == 2).sum()) and s.delivered == n + s.duplicated
    assert abs(s.duplicated / n - dup) < 5 * math.sqrt(dup * (1 - dup) / n)


def test_reorder_sends_that_fraction_at_once_ahead_of_the_delayed_rest():
    n, p, delay_s = 20_000, 0.2, 1.0
    shaper = ChannelShaper(ShapeConfig(delay_s=delay_s, reorder=p), seed=8)
    times = [k * 0.001 for k in range(n)]
    d = delays_of(shaper, times)
    immediate = d == 0.0
    assert np.allclose(d[~immediate], delay_s, rtol=0.0, atol=1e-9)  # the rest: the full delay
    assert shaper.stats.reordered == int(immediate.sum())
    assert abs(immediate.mean() - p) < 5 * math.sqrt(p * (1 - p) / n)


def test_a_reordered_message_moves_next_due_time_earlier():
    shaper = ChannelShaper(ShapeConfig(delay_s=10.0, reorder=1.0), seed=0)
    shaper2 = ChannelShaper(ShapeConfig(delay_s=10.0), seed=0)
    shaper2.offer(0.0, "slow")
    assert shaper2.next_due_time() == 10.0
    shaper.offer(3.0, "fast")
    assert shaper.next_due_time() == 3.0 and shaper.pop_due(3.0) == ["fast"]


# ---------------------------------------------------------------- rate cap and queue


def test_rate_cap_serialises_so_throughput_never_exceeds_rate_bps():
    rate_bps, size = 1_000_000, 1000  # 8 ms per message, offered every 1 ms: 8× oversubscribed
    cfg = ShapeConfig(delay_s=2.0, rate_bps=rate_bps, jitter="normal", jitter_s=0.003)
    shaper = ChannelShaper(cfg, seed=9)
    for k in range(2000):
        shaper.offer(k * 0.001, k, size_bytes=size)
    out = shaper.pop_due_timed(math.inf)
    due = np.array([t for t, _ in out])
    assert [k for _, k in out] == list(range(2000))  # the rate queue is FIFO
    ser_s = 8 * size / rate_bps
    assert np.diff(due).min() >= ser_s - 1e-9
    # bits delivered in any window [a, b] <= rate·(b - a) + one message
    bits = 8 * size * np.arange(1, len(due) + 1)
    for w in (0.05, 0.5, 5.0):
        j = np.searchsorted(due, due + w, side="right") - 1
        assert (bits[j] - bits + 8 * size).max() <= rate_bps * w + 8 * size + 1e-6
    assert abs((len(due) - 1) * 8 * size / (due[-1] - due[0]) - rate_bps) / rate_bps < 1e-6  # saturated: at rate


def test_rate_cap_adds_only_serialisation_time_when_the_link_is_idle():
    shaper = ChannelShaper(ShapeConfig(delay_s=15.0, rate_bps=8_000_000), seed=0)
    for k in range(3):
        shaper.offer(float(k), bytes(10_000))  # size from len(): 10 ms at 8 Mbit/s
    dues = [t for t, _ in shaper.pop_due_timed(math.inf)]
    assert dues == pytest.approx([15.01, 16.01, 17.01], abs=1e-12)


def test_rate_cap_needs_a_size_for_non_bytes_payloads():
    shaper = ChannelShaper(ShapeConfig(rate_bps=1e6), seed=0)
    with pytest.raises(ValueError, match="size_bytes"):
        shaper.offer(0.0, {"not": "bytes"})
    shaper.offer(0.0, {"not": "bytes"}, size_bytes=100)
    assert len(shaper) == 1


def test_full_queue_drops_new_messages_and_counts_them_as_overflow():
    shaper = ChannelShaper(ShapeConfig(delay_s=1.0, queue_limit=100), seed=0)
    for k in range(1000):
        shaper.offer(0.0, k)
    s = shaper.stats
    assert (s.held, s.overflow, s.max_held) == (100, 900, 100)
    assert shaper.pop_due(1.0) == list(range(100))  # the first ones were kept
    shaper.offer(2.0, "again")
    assert shaper.stats.overflow == 900 and len(shaper) == 1


# ---------------------------------------------------------------- determinism and invariants


def _busy_config(**extra) -> ShapeConfig:
    return ShapeConfig(delay_s=0.2, jitter="pareto", jitter_s=0.01, loss=0.1, loss_correlation=0.3,
                       duplicate=0.05, reorder=0.05, **extra)


def _run(cfg: ShapeConfig, seed: int, n: int = 3000) -> list[tuple[float, int]]:
    shaper = ChannelShaper(cfg, seed)
    out = []
    for k in range(n):
        shaper.offer(k * 0.001, k)
        out += shaper.pop_due_timed(k * 0.001)
    return out + shaper.pop_due_timed(math.inf)


def test_same_seed_gives_the_same_deliveries_and_another_seed_does_not():
    cfg = _busy_config()
    assert _run(cfg, 42) == _run(cfg, 42)
    assert _run(cfg, 42) != _run(cfg, 43)


def test_turning_loss_on_does_not_change_the_jitter_each_message_gets():
    jitter = dict(delay_s=1.0, jitter="normal", jitter_s=0.01, allow_reorder_by_jitter=True)
    times = [k * 0.01 for k in range(2000)]
    clean = delays_of(ChannelShaper(ShapeConfig(**jitter), seed=11), times)
    lossy = delays_of(ChannelShaper(ShapeConfig(**jitter, loss=0.3), seed=11), times)
    kept = ~np.isnan(lossy)
    assert 0.6 < kept.mean() < 0.8 and np.array_equal(clean[kept], lossy[kept])


@settings(max_examples=60, deadline=None)
@given(
    delay_s=st.sampled_from([0.0, 0.01, 0.5]),
    jitter=st.sampled_from(["none", "uniform", "normal", "pareto"]),
    loss=st.sampled_from([0.0, 0.2]),
    rho=st.sampled_from([0.0, 0.5]),
    duplicate=st.sampled_from([0.0, 0.3]),
    reorder=st.sampled_from([0.0, 0.2]),
    allow=st.booleans(),
    rate_bps=st.sampled_from([0.0, 100_000.0]),
    limit=st.sampled_from([None, 5]),
    gaps=st.lists(st.sampled_from([0.0, 0.0005, 0.003, 0.02]), min_size=1, max_size=80),
    seed=st.integers(0, 2**32),
)
def test_every_copy_is_accounted_for_and_delivery_order_is_due_order(
        delay_s, jitter, loss, rho, duplicate, reorder, allow, rate_bps, limit, gaps, seed):
    cfg = ShapeConfig(delay_s=delay_s, jitter=jitter, jitter_s=0.0 if jitter == "none" else 0.01,
                      loss=loss, loss_correlation=rho, duplicate=duplicate, reorder=reorder,
                      allow_reorder_by_jitter=allow, rate_bps=rate_bps, queue_limit=limit)
    shaper = ChannelShaper(cfg, seed)
    t, offered_at, out = 0.0, [], []
    for k, gap in enumerate(gaps):
        t += gap
        offered_at.append(t)
        shaper.offer(t, k, size_bytes=100)
        out += [(t, due, j) for due, j in shaper.pop_due_timed(t)]
        s = shaper.stats
        assert s.offered + s.duplicated == s.delivered + s.lost + s.overflow + s.held
        assert s.held == len(shaper) <= cfg.effective_queue_limit
    out += [(math.inf, due, j) for due, j in shaper.pop_due_timed(math.inf)]
    dues = [due for _, due, _ in out]
    assert dues == sorted(dues)  # pop order is due order
    assert all(due >= offered_at[j] for _, due, j in out)  # never before it was sent
    assert all(due <= t_pop + 1e-6 for t_pop, due, _ in out)  # never popped early
    if reorder == 0.0 and (not allow or jitter == "none" or rate_bps > 0):
        order = [j for _, _, j in out]
        assert order == sorted(order)  # FIFO
    s = shaper.stats
    assert s.held == 0 and s.offered == len(gaps)
    assert s.offered + s.duplicated == s.delivered + s.lost + s.overflow


# ---------------------------------------------------------------- validation


@pytest.mark.parametrize("field, value", [
    ("delay_s", -1.0), ("delay_s", math.inf), ("delay_s", "15"), ("jitter", "gauss"), ("jitter_s", -0.1),
    ("loss", 1.5), ("loss", -0.1), ("loss_correlation", 1.0), ("duplicate", 2), ("reorder", -1),
    ("allow_reorder_by_jitter", 1), ("rate_bps", -5), ("queue_limit", 0), ("queue_limit", 2.5),
    ("expected_rate_hz", 0), ("loss", True),
])
def test_bad_shape_config_values_are_refused_naming_the_field_and_value(field, value):
    with pytest.raises(ValueError) as err:
        ShapeConfig(**{field: value})
    message = str(err.value)
    assert f"ShapeConfig.{field}" in message and repr(value) in message and "\n" not in message


def test_jitter_scale_without_a_distribution_is_refused():
    with pytest.raises(ValueError, match="jitter_s=0.01 has no effect"):
        ShapeConfig(jitter_s=0.01)


# ---------------------------------------------------------------- link


def test_link_channels_fall_back_to_their_direction_then_to_the_default():
    default, m2s, frame = ShapeConfig(delay_s=15.0), ShapeConfig(delay_s=10.0), ShapeConfig(delay_s=20.0)
    link = Link(LinkConfig(default=default, directions={"m2s": m2s}, channels={("s2m", "frame"): frame}), seed=1)
    assert link.shaper("m2s", "cmd").config is m2s and link.shaper("m2s", "model").config is m2s
    assert link.shaper("s2m", "frame").config is frame and link.shaper("s2m", "state").config is default
    assert sorted((d, c) for d, c, _ in link) == sorted((d, c) for d, cs in CHANNELS.items() for c in cs)
    with pytest.raises(ValueError, match="s2m.cmd"):
        link.shaper("s2m", "cmd")


def test_link_channels_draw_independent_random_numbers_and_share_a_timer():
    link = Link(ShapeConfig(delay_s=1.0, loss=0.5), seed=3)
    a, b = link.shaper("s2m", "state"), link.shaper("s2m", "params")
    for k in range(200):
        a.offer(k * 0.01, k)
        b.offer(k * 0.01, k)
    assert a.pop_due(math.inf) != b.pop_due(math.inf)
    link.shaper("m2s", "cmd").offer(0.25, "x")
    assert link.next_due_time() == 1.25 and link.stats()["m2s.cmd"].held == 1


# ---------------------------------------------------------------- TOML configuration

EXAMPLE = """
[default]            # applies to every channel unless overridden
delay_s = 15.0
jitter = "normal"
jitter_s = 0.005
[m2s]                # direction defaults
loss = 0.0
[s2m.frame]          # per channel
rate_bps = 8_000_000
loss = 0.01
"""


def test_toml_layers_resolve_field_by_field_from_default_to_direction_to_channel():
    cfg = parse_link_config(EXAMPLE + "[s2m]\nloss = 0.002\n")
    frame, state, cmd = cfg.resolve("s2m", "frame"), cfg.resolve("s2m", "state"), cfg.resolve("m2s", "cmd")
    assert (frame.delay_s, frame.jitter, frame.jitter_s, frame.rate_bps, frame.loss) == (15.0, "normal", 0.005, 8e6, 0.01)
    assert (state.loss, state.rate_bps) == (0.002, 0.0) and (cmd.loss, cmd.delay_s) == (0.0, 15.0)


def test_flags_override_the_file_at_their_scope_and_below():
    cfg = parse_link_config(EXAMPLE + "[s2m.state]\ndelay_s = 5\n",
                            parse_flags(["delay_s=20", "s2m.frame.loss=0.05", "m2s.jitter=uniform"]))
    assert {cfg.resolve(d, c).delay_s for d, cs in CHANNELS.items() for c in cs} == {20.0}
    assert cfg.resolve("s2m", "frame").loss == 0.05 and cfg.resolve("m2s", "model").jitter == "uniform"


def test_jitter_none_on_a_channel_switches_inherited_jitter_off():
    cfg = parse_link_config(EXAMPLE + '[s2m.params]\njitter = "none"\n')
    assert (cfg.resolve("s2m", "params").jitter, cfg.resolve("s2m", "params").jitter_s) == ("none", 0.0)


def test_config_file_loads_from_disk(tmp_path):
    path = tmp_path / "link.toml"
    path.write_text(EXAMPLE)
    assert load_link_config(path).resolve("s2m", "frame").rate_bps == 8e6
    assert load_link_config(None, {"delay_s": 2}).resolve("m2s", "cmd").delay_s == 2.0
    with pytest.raises(ConfigError, match="cannot read"):
        load_link_config(tmp_path / "missing.toml")


@pytest.mark.parametrize("text, key", [
    ("[default]\ndelay_s = -1", "default.delay_s"),
    ("[s2m.frame]\nloss = 1.5", "s2m.frame.loss"),
    ("[m2s]\nloss = -0.5", "m2s.loss"),
    ("[s2m.frme]\nloss = 0.1", "s2m.frme"),
    ("[m2s]\ndelai_s = 1", "m2s.delai_s"),
    ("[m2s.cmd]\nspeed = 3", "m2s.cmd.speed"),
    ("[uplink]\nloss = 0.1", "uplink"),
    ("delay_s = 3", "delay_s"),
    ("[default]\njitter = 'gaussian'", "default.jitter"),
    ("[default]\ndelay_s = '15'", "default.delay_s"),
    ("[m2s.cmd]\nqueue_limit = 1.5", "m2s.cmd.queue_limit"),
    ("[s2m]\njitter_s = 0.01", "s2m.jitter_s"),
    ("[default]\ndelay_s = ", "invalid TOML"),
    ("m2s = 3", "m2s"),
])
def test_bad_toml_is_refused_with_one_line_naming_the_key(text, key):
    with pytest.raises(ConfigError) as err:
        parse_link_config(text, source="link.toml")
    message = str(err.value)
    assert message.startswith("link.toml: ") and key in message and "\n" not in message
    assert isinstance(err.value, ValueError)


@pytest.mark.parametrize("flags, key", [
    ({"s2m.frame.los": 0.1}, "s2m.frame.los"), ({"x2y.loss": 0.1}, "x2y.loss"),
    ({"m2s.frame.loss": 0.1}, "m2s.frame.loss"), ({"loss": 2}, "loss"), ({"a.b.c.d": 1}, "a.b.c.d"),
])
def test_bad_flags_are_refused_naming_the_key(flags, key):
    with pytest.raises(ConfigError, match=f"^flag: .*{key}"):
        parse_link_config(EXAMPLE, flags)


def test_set_flags_parse_toml_values_and_bare_words():
    assert parse_flag("s2m.frame.loss=0.02") == ("s2m.frame.loss", 0.02)
    assert parse_flag("jitter=normal") == ("jitter", "normal")
    assert parse_flag("allow_reorder_by_jitter = true") == ("allow_reorder_by_jitter", True)
    assert parse_flag("rate_bps=8_000_000") == ("rate_bps", 8_000_000)
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        parse_flag("delay_s")


# ---------------------------------------------------------------- tc netem lines


@pytest.mark.parametrize("cfg, expected", [
    (ShapeConfig(delay_s=15.0),
     "tc qdisc add dev eth0 root netem delay 15000ms limit 32000"),
    (ShapeConfig(delay_s=60.0, jitter="normal", jitter_s=0.005, allow_reorder_by_jitter=True),
     "tc qdisc add dev eth0 root netem delay 60000ms 5ms distribution normal limit 122100"),
    (ShapeConfig(delay_s=15.0, jitter="uniform", jitter_s=0.0025),
     "tc qdisc add dev eth0 root netem delay 15000ms 2.5ms rate 32gbit limit 32050"),
    (ShapeConfig(delay_s=15.0, jitter="pareto", jitter_s=0.005, loss=0.01, duplicate=0.001, reorder=0.25,
                 rate_bps=8_000_000, queue_limit=50_000),
     "tc qdisc add dev eth0 root netem delay 15000ms 5ms distribution pareto loss random 1% "
     "duplicate 0.1% reorder 25% rate 8000000bit limit 50000"),
    (ShapeConfig(delay_s=0.5, loss=0.05, loss_correlation=0.8),
     "tc qdisc add dev eth0 root netem delay 500ms loss gemodel 1% 19% 100% 0% limit 3000"),
])
def test_tc_command_spells_the_same_impairments_for_linux_netem(cfg, expected):
    assert tc_command("eth0", cfg) == expected


def test_tc_command_refuses_what_tc_would_refuse():
    with pytest.raises(ConfigError, match="reorder"):
        tc_command("eth0", ShapeConfig(reorder=0.1))
    with pytest.raises(ConfigError, match="iface"):
        tc_command("eth0; rm -rf /", ShapeConfig())


def test_a_byte_budget_bounds_what_a_shaper_holds_and_counts_what_it_refuses():
    s = ChannelShaper(ShapeConfig(delay_s=10.0, duplicate=0.3), seed=1, byte_limit=10_000)
    for i in range(1000):
        s.offer(i * 0.001, b"x" * 100)
    st = s.stats
    assert st.held_bytes <= 10_000 and st.held == st.held_bytes // 100
    assert st.over_budget > 0 and st.offered + st.duplicated == st.delivered + st.lost + st.overflow + st.held
    out = s.pop_due(1e6)
    assert len(out) == st.held and s.stats.held_bytes == 0
    for i in range(50):  # room again
        s.offer(2e6, b"y" * 100)
    assert s.stats.held_bytes == 100 * s.stats.held and s.stats.over_budget == st.over_budget
