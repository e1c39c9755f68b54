"""Every memory policy's read-out takes a fused SDPA kernel: q, k and v share one head size that is
a multiple of 8 (flash attention needs equal sizes, the memory-efficient kernel multiples of 8), and
the per-slot attention mass is computed only where a policy uses it (a clip longer than K)."""

import math

import pytest
import torch
import torch.nn.functional as F

from ppmstereo.config import load_config
from ppmstereo.memory import policy_names
from ppmstereo.memory.readout import attend, fused_head_size
from ppmstereo.networks import build_model

TINY = "configs/model/ppmstereo_tiny.yaml"


def _record_sdpa(monkeypatch):
    calls = []
    real = F.scaled_dot_product_attention

    def spy(q, k, v, *args, **kwargs):
        calls.append((q.shape[-1], k.shape[-1], v.shape[-1], kwargs.get("attn_mask") is not None))
        return real(q, k, v, *args, **kwargs)

    monkeypatch.setattr(F, "scaled_dot_product_attention", spy)
    return calls


def _step(policy: str, frames: int, k: int = 2):
    torch.manual_seed(0)
    cfg = load_config(TINY, [f"model.memory.policy={policy}", f"model.memory.k={k}"]).model
    model = build_model(cfg).train()
    g = torch.Generator().manual_seed(0)
    left = torch.rand(1, frames, 3, 32, 64, generator=g) * 255
    out = model(left, left.roll(-2, dims=-1), iters=2)
    sum(p.mean() for p in out.predictions).backward()
    return cfg


@pytest.mark.parametrize("policy", [p for p in policy_names() if p != "none"])
def test_every_policy_reads_out_on_a_fused_kernel(policy, monkeypatch):
    calls = _record_sdpa(monkeypatch)
    cfg = _step(policy, frames=4)  # T = 4 > K = 2: the banks evict, xmem / rmem need the mass
    assert calls
    for q, k, v, _ in calls:
        assert q == k == v and q % 8 == 0, (policy, q, k, v)
    readout = fused_head_size(cfg.memory.qk_dim, cfg["update"].motion_dim)
    with_mass = fused_head_size(cfg.memory.qk_dim, cfg["update"].motion_dim + 2)
    sizes = {q for q, *_ in calls}
    assert (with_mass in sizes) == (policy in ("xmem", "rmem") and with_mass != readout)
    assert readout in sizes or policy in ("xmem", "rmem")


@pytest.mark.parametrize("policy", ["xmem", "rmem"])
def test_no_mass_where_nothing_is_evicted(policy, monkeypatch):
    calls = _record_sdpa(monkeypatch)
    cfg = _step(policy, frames=2)  # T = K: the bank holds every frame, the mass is never used
    readout = fused_head_size(cfg.memory.qk_dim, cfg["update"].motion_dim)
    assert readout in {q for q, *_ in calls}
    assert all(q == readout for q, *_ in calls if q >= cfg["update"].motion_dim)


@pytest.mark.parametrize("d,c,kk", [(2, 3, 2), (5, 5, 3), (8, 8, 4), (12, 7, 5)])
def test_padded_attention_is_exact(d, c, kk):
    g = torch.Generator().manual_seed(d + c)
    n, s, length = 3, 4, 6
    q, k, v = torch.randn(n, length, d, generator=g), torch.randn(n, kk, s, d, generator=g), torch.randn(n, kk, s, c, generator=g)
    valid = torch.ones(n, kk, dtype=torch.bool)
    valid[1, -1] = False
    for scale in (None, 0.3):
        out, mass = attend(q, k, v, valid=valid, scale=scale, with_mass=True)
        logits = q @ k.reshape(n, kk * s, d).transpose(1, 2) * (1 / math.sqrt(d) if scale is None else scale)
        logits = logits.masked_fill(~valid.repeat_interleave(s, 1)[:, None, :], -math.inf)
        att = logits.softmax(-1)
        torch.testing.assert_close(out, att @ v.reshape(n, kk * s, c))
        torch.testing.assert_close(mass, att.reshape(n, length, kk, s).sum(-1).mean(1))
        plain, none = attend(q, k, v, valid=valid, scale=scale)
        torch.testing.assert_close(plain, out)
        assert none is None
    assert fused_head_size(128, 133) == 136 and fused_head_size(128, 128) == 128 and fused_head_size(32, 37) == 40


def test_readout_dtype_bf16_casts_q_k_v_and_returns_fp32(monkeypatch):
    """``memory.readout_dtype=bf16``: the release's flash call in bf16, its output back in fp32."""
    calls = []
    real = F.scaled_dot_product_attention

    def spy(q, k, v, *args, **kwargs):
        out = real(q, k, v, *args, **kwargs)
        calls.append((q.dtype, k.dtype, v.dtype, q.shape[-2] == k.shape[-2]))
        return out

    monkeypatch.setattr(F, "scaled_dot_product_attention", spy)
    outs = {}
    for dtype in ("auto", "bf16"):
        calls.clear()
        torch.manual_seed(0)
        cfg = load_config(TINY, [f"model.memory.readout_dtype={dtype}"]).model
        model = build_model(cfg).eval()
        for memory in model.memories:  # alpha = 0 at init would hide the read-out
            memory.alpha.data.fill_(1.0)
        left = torch.rand(1, 3, 3, 32, 64, generator=torch.Generator().manual_seed(0)) * 255
        with torch.no_grad():
            out = model(left, left.roll(-2, dims=-1), iters=2)
        outs[dtype] = out.disparity
        readout = [c for c in calls if not c[3]]  # the memory's call: L queries, K*S keys
        assert readout and all(c[:3] == ((torch.bfloat16,) * 3 if dtype == "bf16" else (torch.float32,) * 3)
                               for c in readout), (dtype, readout)
    assert outs["bf16"].dtype == torch.float32
    diff = (outs["bf16"] - outs["auto"]).abs().max().item()
    assert 0 < diff < 0.5  # bf16 rounding, not a different network
    with pytest.raises(ValueError, match="readout_dtype"):
        build_model(load_config(TINY, ["model.memory.readout_dtype=fp16"]).model)
