"""Memory policies (the paper's Table 2): kept/evicted frames on scripted writes and reads, protection,
statistics, determinism of ``random``."""

import math

import pytest
import torch

from ppmstereo.memory import build_memory
from ppmstereo.memory.bank import FrameBank, LatestSelector, MemFlowSelector, RMemSelector, XMemSelector
from ppmstereo.memory.base import MemoryKeys, MemoryState, Selection
from ppmstereo.memory.policies import RandomSelector
from _memory import memory_node

B, CTX, VAL, QK, H, W = 2, 6, 5, 4, 4, 6


def make(policy, **kw):
    cfg = memory_node(policy, qk_dim=QK, **kw)
    torch.manual_seed(0)
    mem = build_memory(cfg, context_dim=CTX, value_dim=VAL)
    with torch.no_grad():
        mem.alpha.fill_(0.5)
    return mem


def forward(mem, t, iters=1, seed=1):
    g = torch.Generator().manual_seed(seed)
    inp = torch.randn(B, t, CTX, H, W, generator=g)
    f_cost = torch.randn(B, t, VAL, H, W, generator=g)
    u = torch.rand(B, t, 1, H, W, generator=g)
    keys = mem.prepare(inp)
    state = mem.init_state(B, t, inp.device, trace=True)
    for _ in range(iters):
        _, state = mem(f_cost, mem.values(f_cost), u, keys, state)
    return state


def dummy_keys(t, b=1):
    z = torch.zeros(b, t, 1, 2, 2)
    return MemoryKeys(q=z, k=z)


def read_sets(selection):
    """Per query of batch 0: sorted frames of the valid slots."""
    idx, valid = selection.indices[0], selection.valid
    out = []
    for t in range(idx.shape[0]):
        ok = [True] * idx.shape[1] if valid is None else valid[0, t].tolist()
        out.append(sorted(int(m) for m, keep in zip(idx[t].tolist(), ok) if keep))
    return out


# ---------------------------------------------------------------- the bank itself


def test_bank_fifo_writes_and_evictions():
    bank = FrameBank(3, batch=1)
    evicted = [int(bank.write(t)[0]) for t in range(6)]
    assert evicted == [-1, -1, -1, 0, 1, 2]
    assert bank.contents() == [[3, 4, 5]]
    idx, valid = bank.read()
    assert valid.all() and sorted(idx[0].tolist()) == [3, 4, 5]


def test_bank_protects_first_frame():
    bank = FrameBank(3, batch=1, protect_first=True)
    seen = []
    for t in range(6):
        bank.write(t)
        seen.append(bank.contents()[0])
    assert seen == [[0], [0, 1], [0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 5]]


def test_bank_priority_eviction_ties_go_to_oldest_and_batches_are_independent():
    bank = FrameBank(3, batch=2, protect_first=True)
    for t in range(3):
        bank.write(t)
    # Batch 0: frame 2 has the lowest priority; batch 1: frames 1 and 2 tie -> oldest (1) goes.
    # Frame 0 has the lowest priority of all in both rows but is protected.
    pri = torch.tensor([[-5.0, 0.7, 0.1], [-5.0, 0.2, 0.2]])
    evicted = bank.write(3, pri)
    assert evicted.tolist() == [2, 1]
    assert bank.contents() == [[0, 1, 3], [0, 2, 3]]


def test_bank_capacity_one_newest_always_enters():
    bank = FrameBank(1, batch=1, protect_first=True)
    for t in range(3):
        bank.write(t)
    assert bank.contents() == [[2]]


def test_bank_rejects_bad_priority_shape():
    bank = FrameBank(2)
    bank.write(0)
    bank.write(1)
    with pytest.raises(ValueError, match=r"\(1, 2\)"):
        bank.write(2, torch.zeros(3))


# ---------------------------------------------------------------- latest / memflow


def test_latest_reads_k_most_recent_frames_up_to_query():
    sel = LatestSelector(3).select(dummy_keys(6), None, MemoryState(torch.zeros(1, 6, 6)), training=True)
    assert read_sets(sel) == [[0], [0, 1], [0, 1, 2], [1, 2, 3], [2, 3, 4], [3, 4, 5]]
    assert sel.valid is not None and sel.valid[0, 0].tolist() == [True, False, False]


def test_memflow_reads_previous_and_current_frame():
    sel = MemFlowSelector().select(dummy_keys(4), None, MemoryState(torch.zeros(1, 4, 4)), training=True)
    assert read_sets(sel) == [[0], [0, 1], [1, 2], [2, 3]]


@pytest.mark.parametrize("policy,k,expect", [
    ("latest", 2, [[0], [0, 1], [1, 2], [2, 3], [3, 4]]),
    ("memflow", 5, [[0], [0, 1], [1, 2], [2, 3], [3, 4]]),
])
def test_bank_policies_through_the_memory_module(policy, k, expect):
    state = forward(make(policy, k=k), t=5)
    picked = state.trace[0][0]
    got = [sorted(m for m in row.tolist() if m >= 0) for row in picked]
    assert got == expect
    # Counts follow the reads: one per frame read.
    assert state.counts[0].sum(-1).tolist() == [len(s) for s in expect]


# ---------------------------------------------------------------- xmem


def test_xmem_evicts_least_used_and_protects_first_and_newest():
    sel = XMemSelector(3)
    extra = sel.init_extra(1, 5, torch.device("cpu"))
    # Frame 0 has the lowest usage of all but is protected.
    extra["usage_sum"] = torch.tensor([[0.0, 1.6, 0.2, 0.6, 1.0]])
    extra["reads"] = torch.tensor([[1.0, 2.0, 2.0, 2.0, 2.0]])  # usage = [0, .8, .1, .3, .5]
    state = MemoryState(torch.zeros(1, 5, 5), extra=extra)
    got = read_sets(sel.select(dummy_keys(5), None, state, training=True))
    # t=3: evict 2 (0.1 < 0.8); t=4: evict 3 (0.3 < 0.8); the newest frame is always read.
    assert got == [[0], [0, 1], [0, 1, 2], [0, 1, 3], [0, 1, 4]]


def test_xmem_observe_accumulates_mass_per_read():
    sel = XMemSelector(2)
    extra = sel.init_extra(1, 3, torch.device("cpu"))
    selection = Selection(
        indices=torch.tensor([[[0, 0], [0, 1], [0, 2]]]),
        valid=torch.tensor([[[True, False], [True, True], [True, True]]]),
    )
    mass = torch.tensor([[[1.0, 0.0], [0.25, 0.75], [0.5, 0.5]]])
    out = sel.observe(selection, mass, extra)
    assert out["usage_sum"].tolist() == [[1.75, 0.75, 0.5]]
    assert out["reads"].tolist() == [[3.0, 1.0, 1.0]]


def test_xmem_end_to_end_mass_is_a_distribution_per_query():
    state = forward(make("xmem", k=3), t=5, iters=2)
    # Each query's attention masses sum to 1 -> usage_sum totals B*T per read-out.
    assert state.extra["usage_sum"].sum().item() == pytest.approx(2 * B * 5, rel=1e-5)
    # reads[m] = number of queries that read frame m = column sums of the counts.
    torch.testing.assert_close(state.extra["reads"], state.counts.sum(dim=1))
    for picked in state.trace:
        assert all(0 in [m for m in row.tolist()] for row in picked[0])  # first frame kept


def test_attention_mass_matches_naive_computation():
    from ppmstereo.memory.readout import attend

    g = torch.Generator().manual_seed(0)
    q, k, v = torch.randn(3, 4, 2, generator=g), torch.randn(3, 2, 4, 2, generator=g), torch.randn(3, 2, 4, 3, generator=g)
    valid = torch.tensor([[True, True], [True, False], [True, True]])
    out, mass = attend(q, k, v, valid=valid, with_mass=True)
    logits = q @ k.reshape(3, 8, 2).transpose(1, 2) / math.sqrt(2)
    logits = logits.masked_fill(~valid.repeat_interleave(4, 1)[:, None, :], -math.inf)
    att = logits.softmax(-1)
    torch.testing.assert_close(out, att @ v.reshape(3, 8, 3))
    torch.testing.assert_close(mass, att.reshape(3, 4, 2, 4).sum(-1).mean(1))


# ---------------------------------------------------------------- rmem


def test_rmem_training_evicts_oldest_but_never_first():
    sel = RMemSelector(3)
    state = MemoryState(torch.zeros(1, 5, 5), extra=sel.init_extra(1, 5, torch.device("cpu")))
    got = read_sets(sel.select(dummy_keys(5), None, state, training=True))
    assert got == [[0], [0, 1], [0, 1, 2], [0, 2, 3], [0, 3, 4]]


def test_rmem_test_time_ucb_eviction():
    sel = RMemSelector(3, ema=0.8, ucb_c=1.5, ucb_offset=8.0)
    rel = [0.9, 0.30, 0.25, 0.0, 0.0]
    reads = [9.0, 0.0, 10.0, 0.0, 0.0]
    extra = {"relevance": torch.tensor([rel]), "reads": torch.tensor([reads])}
    total = sum(reads)
    ucb = [r + 1.5 * math.sqrt(math.log(total) / (n + 8.0)) for r, n in zip(rel, reads)]
    # Frame 2 is more relevant than 3 but has been read often: its bound is lower.
    assert ucb[2] < ucb[3] < ucb[1]
    torch.testing.assert_close(sel.ucb(extra)[0], torch.tensor(ucb))
    state = MemoryState(torch.zeros(1, 5, 5), extra=extra)
    got = read_sets(sel.select(dummy_keys(5), None, state, training=False))
    # t=3: bank {0,1,2} -> evict 2 (lowest UCB); t=4: bank {0,1,3} -> evict 3.
    assert got == [[0], [0, 1], [0, 1, 2], [0, 1, 3], [0, 1, 4]]


def test_rmem_observe_ema():
    sel = RMemSelector(2, ema=0.8)
    extra = {"relevance": torch.tensor([[0.5, 0.0, 0.3]]), "reads": torch.tensor([[2.0, 0.0, 0.0]])}
    selection = Selection(indices=torch.tensor([[[0, 1], [0, 1]]]))
    mass = torch.tensor([[[1.0, 0.0], [1.0, 0.4]]])
    out = sel.observe(selection, mass, extra)
    # frame 0: 0.8*0.5 + 0.2*1.0; frame 1: first reads set the mean mass 0.2; frame 2 untouched.
    torch.testing.assert_close(out["relevance"], torch.tensor([[0.6, 0.2, 0.3]]))
    assert out["reads"].tolist() == [[4.0, 2.0, 0.0]]


def test_rmem_module_train_vs_eval():
    mem = make("rmem", k=2)
    mem.train()
    picked = forward(mem, t=4).trace[0][0]
    assert [sorted(r.tolist()) for r in picked] == [[-1, 0], [0, 1], [0, 2], [0, 3]]
    mem.eval()
    state = forward(mem, t=4, iters=3)
    assert state.extra["reads"].sum() > 0 and torch.isfinite(state.extra["relevance"]).all()


# ---------------------------------------------------------------- random


def test_random_is_seeded_and_reproducible():
    def picks(seed, iters=3, t=6):
        return torch.stack(forward(make("random", k=3, seed=seed), t=t, iters=iters).trace)

    a, b, c = picks(0), picks(0), picks(1)
    assert torch.equal(a, b)
    assert not torch.equal(a, c)
    assert not torch.equal(a[0], a[1])  # a new draw at every read-out
    assert a.shape == (3, B, 6, 3)
    for row in a.reshape(-1, 3).tolist():
        assert len(set(row)) == 3 and all(0 <= m < 6 for m in row)


def test_random_k_ge_t_reads_all():
    sel = RandomSelector(9, seed=0)
    out = sel.select(dummy_keys(3), None, MemoryState(torch.zeros(1, 3, 3)), training=True)
    assert out.indices[0].tolist() == [[0, 1, 2]] * 3


def test_full_reads_every_frame():
    state = forward(make("full"), t=3)
    assert state.trace[0][0].tolist() == [[0, 1, 2]] * 3
