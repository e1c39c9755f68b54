"""Pick (top-K, counts), play (weights, PE) and the attention read-out (paper §3.6)."""

import math

import pytest
import torch

from ppmstereo.memory import build_memory, policy_names
from ppmstereo.memory.pick import add_counts, top_k
from ppmstereo.memory.play import LearnedTemporalPE, SinusoidTemporalPE, play_weights
from _memory import memory_node

B, CTX, VAL, QK, H, W = 2, 6, 5, 4, 4, 6


def make(policy="ppm", **kw):
    cfg = memory_node(policy, qk_dim=QK, **kw)
    torch.manual_seed(0)
    return build_memory(cfg, context_dim=CTX, value_dim=VAL)


def inputs(t, seed=1, positive=False):
    g = torch.Generator().manual_seed(seed)
    inp = torch.randn(B, t, CTX, H, W, generator=g)
    f_cost = torch.randn(B, t, VAL, H, W, generator=g)
    u = torch.rand(B, t, 1, H, W, generator=g)
    if positive:
        inp = inp.abs()
    return inp, f_cost, u


def run(mem, t, iters=1, seed=1, alpha=0.5, positive=False, trace=True):
    inp, f_cost, u = inputs(t, seed, positive)
    with torch.no_grad():
        if hasattr(mem, "alpha"):
            mem.alpha.fill_(alpha)
        if positive:
            mem.to_qk.weight.abs_()
    keys = mem.prepare(inp)
    state = mem.init_state(B, t, inp.device, trace=trace)
    outs = []
    for _ in range(iters):
        v = mem.values(f_cost)
        out, state = mem(f_cost, v, u, keys, state)
        outs.append(out)
    return outs, state, (inp, f_cost, u, keys)


# ---------------------------------------------------------------- pick


def test_top_k_picks_largest_and_caps_at_t():
    s = torch.tensor([[[0.1, 0.9, 0.5, 0.3]]])
    idx, val = top_k(s, 2)
    assert idx.tolist() == [[[1, 2]]] and val[0, 0].tolist() == pytest.approx([0.9, 0.5])
    idx, _ = top_k(s, 7)  # K >= T reads every frame
    assert sorted(idx[0, 0].tolist()) == [0, 1, 2, 3]


def test_add_counts_exactly_one_per_pick():
    counts = torch.zeros(1, 2, 4)
    idx = torch.tensor([[[1, 3], [0, 1]]])
    valid = torch.tensor([[[True, True], [True, False]]])
    out = add_counts(counts, idx, valid)
    assert out.tolist() == [[[0, 1, 0, 1], [1, 0, 0, 0]]]
    assert counts.sum() == 0  # out of place


def test_ppm_counts_rise_by_one_per_pick_over_iterations():
    mem = make(k=2)
    _, state, _ = run(mem, t=5, iters=4)
    assert state.iteration == 4 and len(state.trace) == 4
    expect = torch.zeros(B, 5, 5)
    for picked in state.trace:
        assert picked.shape == (B, 5, 2)
        for b in range(B):
            for t in range(5):
                assert len(set(picked[b, t].tolist())) == 2
                for m in picked[b, t].tolist():
                    expect[b, t, m] += 1
    assert torch.equal(state.counts, expect)
    assert state.counts.sum(-1).eq(8).all()  # K per read-out per query


def test_ppm_trace_matches_qam_top_k():
    mem = make(k=2)
    inp, f_cost, u = inputs(5)
    keys = mem.prepare(inp)
    state = mem.init_state(B, 5, inp.device, trace=True)
    want = torch.topk(mem.selector.scores(keys, u, state), 2, dim=-1).indices
    _, state = mem(f_cost, mem.values(f_cost), u, keys, state)
    assert torch.equal(state.trace[0], want)


def test_redundancy_rotates_picks():
    # With only the redundancy term, a frame picked at iteration n scores lower at n+1.
    mem = make(k=1, use_confidence=False, similarity="none")
    _, state, _ = run(mem, t=3, iters=3)
    picks = torch.stack(state.trace, 0)[:, 0, 0, 0].tolist()  # batch 0, query 0
    assert sorted(picks) == [0, 1, 2]


def test_pick_off_reads_all_frames():
    mem = make(k=2, pick=False)
    _, state, _ = run(mem, t=4)
    assert state.trace[0].shape == (B, 4, 4)


# ---------------------------------------------------------------- play


def test_play_weights_sum_and_mean():
    s = torch.tensor([[[1.0, 3.0]]])
    assert play_weights(s, mode="sum").tolist() == [[[0.25, 0.75]]]
    assert play_weights(s, mode="mean").tolist() == [[[0.5, 1.5]]]
    valid = torch.tensor([[[True, False]]])
    assert play_weights(s, valid, mode="sum").tolist() == [[[1.0, 0.0]]]
    # Degenerate rows (non-positive sum) fall back to uniform weights instead of 0/0.
    assert play_weights(torch.tensor([[[0.0, -1.0]]]), mode="sum").tolist() == [[[0.5, 0.5]]]


def test_learned_pe_interpolation():
    pe = LearnedTemporalPE(5, 3)
    table = pe.table.detach()
    assert torch.equal(pe(5), pe.table)
    torch.testing.assert_close(pe(3), table[[0, 2, 4]])
    nine = pe(9).detach()
    torch.testing.assert_close(nine[::2], table)
    torch.testing.assert_close(nine[1], 0.5 * (table[0] + table[1]))
    torch.testing.assert_close(pe(1), table[:1])
    assert LearnedTemporalPE(1, 3)(4).shape == (4, 3)


def test_sinusoid_pe_values_and_t1():
    pe = SinusoidTemporalPE(4)
    one = pe(1)
    assert torch.isfinite(one).all() and one[0].tolist() == [0.0, 1.0, 0.0, 1.0]
    three = pe(3)  # positions 0, 0.5, 1
    assert three[2, 0].item() == pytest.approx(math.sin(1.0))
    assert three[2, 1].item() == pytest.approx(math.cos(1.0))
    assert three[1, 2].item() == pytest.approx(math.sin(0.5 / 100.0))
    assert SinusoidTemporalPE(5)(2).shape == (2, 5)  # odd dims


# ---------------------------------------------------------------- read-out


def test_alpha_zero_returns_f_cost_unchanged():
    mem = make(k=2)
    (out,), _, (_, f_cost, _, _) = run(mem, t=4, alpha=0.0)
    assert torch.equal(out, f_cost)


def test_readout_equals_naive_softmax_attention():
    mem = make(k=2)
    (out,), state, (inp, f_cost, u, keys) = run(mem, t=4, alpha=0.7, positive=True)
    v = mem.values(f_cost)
    fresh = mem.init_state(B, 4, inp.device)
    scores = mem.selector.scores(keys, u, fresh)  # all positive here: S/ΣS is the plain formula
    assert (scores > 0).all()
    pe = mem.pe(4)
    picked = state.trace[0]
    expect = torch.empty_like(f_cost)
    for b in range(B):
        for t in range(4):
            ids = picked[b, t]
            w = scores[b, t, ids] / scores[b, t, ids].sum()
            q = (keys.q[b, t] + pe[t][:, None, None]).flatten(1).t()  # (hw, D)
            ks = [(w[j] * keys.k[b, m] + pe[m][:, None, None]).flatten(1).t() for j, m in enumerate(ids)]
            vs = [v[b, m].flatten(1).t() for m in ids]
            att = torch.softmax(q @ torch.cat(ks).t() / math.sqrt(QK), dim=-1)
            expect[b, t] = f_cost[b, t] + 0.7 * (att @ torch.cat(vs)).t().reshape(VAL, H, W)
    torch.testing.assert_close(out, expect, atol=1e-5, rtol=1e-5)


def test_official_softmax_scale_and_mean_weights_run():
    mem = make(k=2, softmax_scale="official", weights="mean", pe="sinusoid", similarity="official",
               redundancy="official")
    assert mem.softmax_scale == pytest.approx(QK ** -0.5 * math.log(2 * QK) / math.log(12000))
    (out,), _, _ = run(mem, t=3, iters=1)
    assert torch.isfinite(out).all()


@pytest.mark.parametrize("play", [True, False])
def test_ppm_with_k_ge_t_and_no_weights_equals_full(play):
    ppm = make("ppm", k=9, weights="none", play=play)
    full = make("full", play=play)
    full.load_state_dict(ppm.state_dict())
    (a,), _, _ = run(ppm, t=4)
    (b,), _, _ = run(full, t=4)
    torch.testing.assert_close(a, b, atol=1e-6, rtol=1e-5)


@pytest.mark.parametrize("policy", [p for p in policy_names() if p != "none"])
def test_every_parameter_gets_a_gradient(policy):
    mem = make(policy, k=2)
    mem.train()
    (out,), _, _ = run(mem, t=4, alpha=0.5)
    out.square().mean().backward()
    for name, p in mem.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name


def test_none_policy_is_identity_with_value_projection():
    mem = make("none")
    (out,), state, (_, f_cost, _, _) = run(mem, t=3)
    assert torch.equal(out, f_cost) and mem.out_channels == VAL and state.iteration == 1
    assert mem.values(f_cost).shape == f_cost.shape


@pytest.mark.parametrize("policy", policy_names())
@pytest.mark.parametrize("variant", [{}, {"pe": "sinusoid", "similarity": "official",
                                          "redundancy": "official", "weights": "mean",
                                          "softmax_scale": "official"}])
def test_no_nan_at_t1(policy, variant):
    mem = make(policy, **variant)
    mem.eval()
    outs, _, _ = run(mem, t=1, iters=2)
    assert outs[-1].shape == (B, 1, VAL, H, W) and torch.isfinite(outs[-1]).all()


def test_shape_errors_name_shapes():
    mem = make(k=2)
    inp, f_cost, u = inputs(3)
    keys = mem.prepare(inp)
    v = mem.values(f_cost)
    with pytest.raises(ValueError, match=r"\(2, 3, 3\)"):
        mem(f_cost, v, u, keys, mem.init_state(B, 4, inp.device))
    with pytest.raises(ValueError, match="f_cost"):
        mem.values(f_cost[:, :, :2])
    with pytest.raises(ValueError, match="confidence"):
        mem(f_cost, v, u[..., :2], keys, mem.init_state(B, 3, inp.device))
    with pytest.raises(ValueError, match="memory.policy"):
        make("nosuch")
