"""Read-out diagnostics: exact probed attention rows, share, picks, and that they are
computed only when a state asks for them and never change the read-out."""

import math

import pytest
import torch

from ppmstereo.memory import build_memory
from ppmstereo.memory.stats import (
    attention_probe,
    flat_scalars,
    probe_positions,
    readout_share,
    stats_record,
    summarize_states,
    summarize_stats,
)
from _memory import memory_node

B, CTX, VAL, QK, H, W = 2, 6, 5, 4, 4, 6


def make(policy="ppm", **kw):
    cfg = memory_node(policy, qk_dim=QK, **kw)
    torch.manual_seed(0)
    return build_memory(cfg, context_dim=CTX, value_dim=VAL)


def step(mem, t, stats, alpha=0.5, queries=256):
    g = torch.Generator().manual_seed(3)
    inp = torch.randn(B, t, CTX, H, W, generator=g)
    f_cost = torch.randn(B, t, VAL, H, W, generator=g)
    u = torch.rand(B, t, 1, H, W, generator=g)
    with torch.no_grad():
        if hasattr(mem, "alpha"):
            mem.alpha.fill_(alpha)
    keys = mem.prepare(inp)
    state = mem.init_state(B, t, inp.device, stats=stats, stats_queries=queries)
    out, state = mem(f_cost, mem.values(f_cost), u, keys, state)
    out2, state = mem(f_cost, mem.values(f_cost), u, keys, state)
    return (out, out2), state, f_cost


def test_probe_positions_are_distinct_evenly_spaced_and_capped():
    assert probe_positions(10, 4).tolist() == [0, 2, 5, 7]
    assert probe_positions(3, 256).tolist() == [0, 1, 2]
    with pytest.raises(ValueError):
        probe_positions(0, 4)


def test_probe_matches_explicit_softmax_with_a_masked_slot():
    g = torch.Generator().manual_seed(0)
    q = torch.randn(3, 7, 4, generator=g)
    k = torch.randn(3, 2, 5, 4, generator=g)
    valid = torch.tensor([[True, True], [True, False], [False, True]])
    ent, std, mass = attention_probe(q, k, valid=valid, scale=0.7, queries=3)
    pos = probe_positions(7, 3)
    for n in range(3):
        keys = k[n][valid[n]].reshape(-1, 4)
        logits = q[n, pos] @ keys.t() * 0.7
        p = torch.softmax(logits, -1)
        want = (-(p * p.log()).sum(-1) / math.log(keys.shape[0])).mean()
        assert ent[n].item() == pytest.approx(want.item(), rel=1e-5)
        assert std[n].item() == pytest.approx(logits.std(-1, unbiased=False).mean().item(), rel=1e-5)
        slot_mass = torch.zeros(2)
        slot_mass[valid[n]] = p.reshape(len(pos), -1, 5).sum(-1).mean(0)
        torch.testing.assert_close(mass[n], slot_mass)


def test_probe_uniform_and_one_hot_extremes():
    k = torch.randn(1, 3, 4, 2)
    ent, std, mass = attention_probe(torch.zeros(1, 5, 2), k)  # all logits 0: uniform
    assert ent.item() == pytest.approx(1.0) and std.item() == pytest.approx(0.0, abs=1e-7)
    torch.testing.assert_close(mass, torch.full((1, 3), 1 / 3))
    k = torch.zeros(1, 1, 4, 2)
    k[0, 0, 2] = torch.tensor([100.0, 0.0])
    ent, _, _ = attention_probe(torch.tensor([[[1.0, 0.0]]]), k, scale=1.0)
    assert ent.item() < 1e-6  # all mass on one key


def test_probe_chunks_give_the_same_rows(monkeypatch):
    import ppmstereo.memory.stats as stats

    g = torch.Generator().manual_seed(1)
    q, k = torch.randn(5, 6, 3, generator=g), torch.randn(5, 2, 4, 3, generator=g)
    whole = attention_probe(q, k)
    monkeypatch.setattr(stats, "_MAX_LOGITS", 1)  # one sequence per chunk
    for a, b in zip(whole, attention_probe(q, k)):
        torch.testing.assert_close(a, b)


def test_stats_only_when_asked_and_readout_unchanged():
    mem = make(k=2)
    (a, a2), off, _ = step(mem, 4, stats=False)
    (b, b2), on, f_cost = step(mem, 4, stats=True)
    assert off.stats is None
    assert torch.equal(a, b) and torch.equal(a2, b2)
    assert len(on.stats) == 2
    s = on.stats[0]
    assert s.alpha.item() == 0.5 and s.entropy.shape == (B, 4) and s.share.shape == (B, 4)
    assert s.picked.shape == (B, 4, 2) and s.mass.shape == (B, 4, 2)
    torch.testing.assert_close(s.mass.sum(-1), torch.ones(B, 4))
    assert ((s.entropy > 0) & (s.entropy <= 1)).all()
    # share = ||alpha out|| / ||F_cost||, out = (F_agg - F_cost) / alpha
    want = ((b - f_cost).flatten(2).norm(dim=-1) / f_cost.flatten(2).norm(dim=-1))
    torch.testing.assert_close(s.share, want)


def test_share_is_zero_at_alpha_zero():
    mem = make(k=2)
    _, state, _ = step(mem, 3, stats=True, alpha=0.0)
    assert state.stats[0].share.abs().max() == 0
    out = torch.randn(1, 2, 3, 2, 2)
    assert readout_share(torch.zeros(1), out, out).abs().max() == 0
    torch.testing.assert_close(readout_share(torch.tensor([2.0]), out, out), torch.full((1, 2), 2.0))


def test_bank_policy_marks_empty_slots_and_none_adds_nothing():
    mem = make("latest", k=3)
    _, state, _ = step(mem, 4, stats=True)
    picked, mass = state.stats[0].picked[0], state.stats[0].mass[0]
    assert sorted(picked[0].tolist()) == [-1, -1, 0]  # frame 0 reads itself only
    assert sorted(picked[3].tolist()) == [1, 2, 3]
    assert (mass[picked < 0] == 0).all() and mass[0][picked[0] == 0].item() == pytest.approx(1.0)
    none = make("none")
    _, state, _ = step(none, 3, stats=True)
    assert state.stats == []


def test_summaries_and_records():
    mem = make(k=2)
    _, state, _ = step(mem, 4, stats=True)
    summ = summarize_stats(state.stats)
    assert set(summ) == {"alpha", "entropy", "logit_std", "share", "self_mass", "self_pick", "pick_distance"}
    assert summ["alpha"] == 0.5 and 0 <= summ["self_pick"] <= 1
    both = summarize_states([state, state], ["1/16", "1/8"])
    tags = flat_scalars(both)
    assert tags["memory/1_16/alpha"] == 0.5 and "memory/1_8/entropy" in tags
    rec = stats_record(state.stats)
    assert len(rec["picked"]) == 2 and len(rec["picked"][0]) == 4 and len(rec["mass"][0][0]) == 2
