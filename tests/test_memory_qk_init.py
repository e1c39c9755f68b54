"""Initialisation of the read-out's to_qk and temporal PE (ours; docs/memory.md): the config keys, what they
do to the weights and to the attention entropy at init, and that the released preset keeps the
default (a converted checkpoint overwrites any init anyway)."""

import pytest
import torch

from ppmstereo.config import load_config
from ppmstereo.memory import build_memory, init_qk
from ppmstereo.memory.stats import summarize_stats
from _memory import memory_node

CTX, VAL, QK = 16, 8, 16


def make(**kw):
    torch.manual_seed(0)
    return build_memory(memory_node(qk_dim=QK, k=3, **kw), context_dim=CTX, value_dim=VAL)


def test_tied_copies_q_rows_onto_k_rows_and_gain_scales():
    default, tied = make(), make(qk_init="tied", qk_init_gain=3.0)
    w0, w1 = default.to_qk.weight, tied.to_qk.weight
    assert torch.equal(w1[:QK], w1[QK:]) and not torch.equal(w0[:QK], w0[QK:])
    torch.testing.assert_close(w1[:QK], 3.0 * w0[:QK])  # same draws, scaled
    w = torch.randn(4, 2, 1, 1)
    assert torch.equal(init_qk(w.clone(), "default", 1.0), w)
    with pytest.raises(ValueError, match="qk_init"):
        make(qk_init="xavier")
    with pytest.raises(ValueError, match="qk_init_gain"):
        make(qk_init_gain=0.0)


def test_identity_v_init_makes_v_equal_f_cost():
    for policy in ("ppm", "none"):  # none keeps to_v for the confidence head: same init
        mem = make(policy=policy, v_init="identity")
        f_cost = torch.randn(2, 3, VAL, 4, 5)
        torch.testing.assert_close(mem.values(f_cost), f_cost)
        assert not torch.allclose(make(policy=policy).values(f_cost), f_cost)
    from ppmstereo.memory import init_v

    with pytest.raises(ValueError, match="square"):
        init_v(torch.zeros(4, 3, 1, 1), "identity")
    with pytest.raises(ValueError, match="v_init"):
        make(v_init="zeros")


def test_init_options_draw_the_same_random_numbers():
    """Changing an init never shifts the other modules' random draws (same weights elsewhere)."""
    a, b = make(), make(v_init="identity", qk_init="tied", qk_init_gain=2.0)
    torch.testing.assert_close(a.pe.table, b.pe.table)


def test_pe_init_std_key():
    assert make(pe_init_std=0.0).pe.table.abs().max() == 0
    assert make(pe_init_std=1.0).pe.table.std() > 0.5
    assert make().pe.table.std() < 0.05  # default 0.02


def _entropy(mem, t=4, seed=1):
    g = torch.Generator().manual_seed(seed)
    inp = torch.rand(1, t, CTX, 6, 8, generator=g)  # relu-like context: non-negative
    f_cost = torch.randn(1, t, VAL, 6, 8, generator=g)
    u = torch.rand(1, t, 1, 6, 8, generator=g)
    state = mem.init_state(1, t, inp.device, stats=True)
    with torch.no_grad():
        _, state = mem(f_cost, mem.values(f_cost), u, mem.prepare(inp), state)
    return summarize_stats(state.stats)["entropy"]


def test_tied_gain_makes_the_attention_non_uniform_at_init():
    assert _entropy(make()) > 0.999  # the bootstrap problem: uniform attention
    assert _entropy(make(qk_init="tied", qk_init_gain=10.0)) < 0.9


def _readout_and_grads(mem, t=4):
    g = torch.Generator().manual_seed(2)
    inp = torch.rand(1, t, CTX, 6, 8, generator=g)
    f_cost = torch.randn(1, t, VAL, 6, 8, generator=g)
    u = torch.rand(1, t, 1, 6, 8, generator=g)
    state = mem.init_state(1, t, inp.device)
    keys, v = mem.prepare(inp), mem.values(f_cost)
    f_agg, _ = mem(f_cost, v, u, keys, state)
    f_agg.square().sum().backward()
    with torch.no_grad():
        out, _ = mem.readout(v, keys, mem.selector.select(keys, u, mem.init_state(1, t, inp.device), training=True))
    return f_cost, f_agg.detach(), out


def test_alpha_init_sets_the_gate_and_opens_the_read_out_to_gradients():
    """F_agg = F_cost + alpha * read-out at init; at alpha = 0 (released) q, k, v get no gradient."""
    closed, opened = make(v_init="identity"), make(v_init="identity", alpha_init=0.25)
    f_cost, f_agg, _ = _readout_and_grads(closed)
    torch.testing.assert_close(f_agg, f_cost)  # the no-memory baseline
    assert closed.to_qk.weight.grad.abs().max() == 0 and closed.to_v.weight.grad.abs().max() == 0
    assert closed.alpha.grad.abs() > 0  # only alpha learns at first
    f_cost, f_agg, out = _readout_and_grads(opened)
    assert float(opened.alpha.detach()) == 0.25
    torch.testing.assert_close(f_agg, f_cost + 0.25 * out)
    assert opened.to_qk.weight.grad.abs().max() > 0 and opened.to_v.weight.grad.abs().max() > 0
    assert torch.equal(closed.to_qk.weight, opened.to_qk.weight)  # no other draw changes
    with pytest.raises(ValueError, match="alpha_init"):
        make(alpha_init=float("nan"))


def test_presets_keep_or_set_the_init():
    official = load_config("configs/model/ppmstereo_official.yaml").model.memory
    assert official.qk_init == "default" and official.qk_init_gain == 1.0 and official.pe_init_std == 0.02
    assert official.v_init == "default" and official.alpha_init == 0.0
    for name in ("ppmstereo", "ppmstereo_tiny"):
        mem = load_config(f"configs/model/{name}.yaml").model.memory
        assert mem.qk_init in ("default", "tied") and mem.qk_init_gain > 0
