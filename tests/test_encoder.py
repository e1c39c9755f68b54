"""Feature encoder, SST block, feature pyramid, context encoder, position encodings."""

import math

import pytest
import torch

from ppmstereo.encoder import (
    ContextCNN,
    split_context,
    FeatureEncoder,
    FeaturePyramid,
    SSTBlock,
    encode_pair,
    interpolate_time,
    linear_attention,
    sine_position_encoding_2d,
)


def test_feature_encoder_stride_and_shared_batch():
    torch.manual_seed(0)
    enc = FeatureEncoder(out_channels=32, stem_channels=16, stage_channels=(16, 24, 32))
    a, b = torch.randn(2, 3, 64, 96), torch.randn(2, 3, 64, 96)
    fa, fb = encode_pair(enc, a, b)
    assert fa.shape == (2, 32, 16, 24) and enc.out_channels == 32
    # Instance norm is per sample: running both views as one batch equals separate runs.
    torch.testing.assert_close(fb, enc(b), rtol=1e-4, atol=1e-5)
    with pytest.raises(ValueError, match=r"\(2, 1, 64, 96\)"):
        enc(torch.randn(2, 1, 64, 96))


def test_sine_position_encoding_values():
    pe = sine_position_encoding_2d(8, 3, 5, "cpu", torch.float32)
    assert pe.shape == (1, 8, 3, 5)
    x = torch.arange(1, 6, dtype=torch.float32)
    y = torch.arange(1, 4, dtype=torch.float32)
    torch.testing.assert_close(pe[0, 0, 1], torch.sin(x))  # channel 0: sin(x), frequency 1
    torch.testing.assert_close(pe[0, 3, :, 2], torch.cos(y))  # channel 3: cos(y)
    torch.testing.assert_close(pe[0, 4, 0], torch.sin(x * math.exp(-math.log(1e4) / 2)))
    with pytest.raises(ValueError, match="% 4"):
        sine_position_encoding_2d(6, 2, 2, "cpu", torch.float32)


def test_interpolate_time():
    emb = torch.arange(5.0).view(1, 5, 1).expand(1, 5, 2)
    assert interpolate_time(emb, 5) is emb
    out = interpolate_time(emb, 6)  # nearest, as released: source index floor(i * 5 / 6)
    torch.testing.assert_close(out[0, :, 0], torch.tensor([0.0, 0.0, 1.0, 2.0, 3.0, 4.0]))
    assert interpolate_time(emb, 1)[0, 0, 0] == 0


def test_linear_attention_matches_naive():
    g = torch.Generator().manual_seed(0)
    q, k, v = (torch.randn(2, n, 2, 4, generator=g) for n in (5, 7, 7))
    out = linear_attention(q, k, v)
    fq, fk = torch.nn.functional.elu(q) + 1, torch.nn.functional.elu(k) + 1
    sim = torch.einsum("nlhd,nshd->nhls", fq, fk)
    ref = torch.einsum("nhls,nshv->nlhv", sim / sim.sum(-1, keepdim=True), v)
    torch.testing.assert_close(out, ref, rtol=1e-4, atol=1e-5)


def _perturb_zero_init(module):
    with torch.no_grad():
        for p in module.parameters():
            if p.abs().sum() == 0:
                p.normal_(0, 0.1)


def test_sst_mixes_frames_and_views_but_not_batches():
    torch.manual_seed(0)
    sst = SSTBlock(dim=16, depth=1, heads=2, time_embed_frames=5)
    _perturb_zero_init(sst)  # temporal output and time embedding start at zero
    left, right = torch.randn(2, 3, 16, 2, 3), torch.randn(2, 3, 16, 2, 3)
    l0, r0 = sst(left, right)
    assert l0.shape == left.shape and r0.shape == right.shape
    l2 = left.clone()
    l2[0, 0] += 1.0  # change frame 0 of batch 0, left view
    l1, r1 = sst(l2, right)
    assert (l1[0, 1] - l0[0, 1]).abs().max() > 1e-4  # temporal attention: other frames see it
    assert (r1[0, 0] - r0[0, 0]).abs().max() > 1e-4  # cross attention: the right view sees it
    torch.testing.assert_close(l1[1], l0[1])  # other batch elements do not
    torch.testing.assert_close(r1[1], r0[1])
    with pytest.raises(ValueError, match="SSTBlock"):
        sst(left, right[:, :2])


def test_sst_any_number_of_frames():
    sst = SSTBlock(dim=16, depth=1, heads=2, time_embed_frames=5)
    for t in (1, 3, 7):
        out, _ = sst(torch.randn(1, t, 16, 2, 2), torch.randn(1, t, 16, 2, 2))
        assert out.shape == (1, t, 16, 2, 2) and torch.isfinite(out).all()


def test_feature_pyramid_scales():
    torch.manual_seed(0)
    pyr = FeaturePyramid(SSTBlock(dim=16, depth=1, heads=2))
    left, right = torch.randn(6, 16, 16, 24), torch.randn(6, 16, 16, 24)
    (l16, r16), (l8, r8), (l4, r4) = pyr(left, right, frames=3)
    assert l16.shape == (6, 16, 4, 6) and l8.shape == (6, 16, 8, 12) and l4 is left
    # 1/8 = mean of avg-pool x2 and the upsampled 1/16 output.
    up = torch.nn.functional.interpolate(l16, size=(8, 12), mode="bilinear", align_corners=True)
    torch.testing.assert_close(l8, 0.5 * (torch.nn.functional.avg_pool2d(left, 2) + up))
    with pytest.raises(ValueError, match="multiple"):
        pyr(left, right, frames=4)


def test_context_cnn_scales_and_split():
    torch.manual_seed(0)
    ctx = ContextCNN(out_channels=14, base_channels=8)
    out = ctx(torch.randn(2, 3, 64, 96))
    assert [tuple(x.shape) for x in out] == [(2, 14, 4, 6), (2, 14, 8, 12), (2, 14, 16, 24)]
    feat = torch.randn(2, 14, 4, 6)
    net, inp = split_context(feat, out[0], hidden_dim=8)
    torch.testing.assert_close(net, torch.tanh((feat[:, :8] + out[0][:, :8]) / 2))  # averaged, then tanh
    torch.testing.assert_close(inp, torch.relu((feat[:, 8:] + out[0][:, 8:]) / 2))
    net, inp = split_context(feat, None, hidden_dim=8)  # DynamicStereo: the split alone
    torch.testing.assert_close(net, feat[:, :8].tanh())
    with pytest.raises(ValueError, match="extra context"):
        split_context(feat, out[1], hidden_dim=8)


def test_convnext_context_local_weights(tmp_path):
    from ppmstereo.backbones.convnext_v2 import ConvNeXtV2, build_convnext_context

    assert build_convnext_context(None, 8) is not None  # weights to come from a checkpoint
    with pytest.raises(FileNotFoundError, match="not found"):
        build_convnext_context(str(tmp_path / "missing.pt"), 8)
    bad = tmp_path / "bad.pt"
    torch.save({"model": {"stages.0.0.dwconv.weight": torch.zeros(96, 1, 7, 7)}}, bad)
    with pytest.raises(ValueError, match="missing"):
        build_convnext_context(str(bad), 8)
    torch.save({"stages.0.0.dwconv.weight": torch.zeros(1)}, bad)
    with pytest.raises(ValueError, match="do not match"):
        build_convnext_context(str(bad), 8)
    good = tmp_path / "convnextv2_tiny.pt"
    sd = {f"cnet.convnext.{k}": v for k, v in ConvNeXtV2().state_dict().items()}
    sd["cnet.convnext.head.weight"] = torch.zeros(1000, 768)  # the classifier is ignored
    torch.save(sd, good)
    ctx = build_convnext_context(str(good), 14)
    out = ctx(torch.randn(1, 3, 64, 64))
    assert [tuple(x.shape) for x in out] == [(1, 14, 4, 4), (1, 14, 8, 8), (1, 14, 16, 16)]
    assert not any(p.requires_grad for p in ctx.convnext.parameters())  # frozen backbone
    ctx.train()
    assert not ctx.convnext.training  # frozen backbone stays in eval mode


def test_convnext_weights_refused_before_anything_is_loaded(tmp_path):
    from ppmstereo.backbones.convnext_v2 import ConvNeXtV2, load_convnext_weights

    backbone = ConvNeXtV2()
    before = {k: v.clone() for k, v in backbone.state_dict().items()}
    sd = {k: torch.ones_like(v) for k, v in before.items()}
    del sd["stages.3.2.pwconv2.bias"]  # one tensor missing, the rest would load
    path = tmp_path / "partial.pt"
    torch.save(sd, path)
    with pytest.raises(ValueError, match=r"ConvNeXt-V2-Tiny: 1 missing \[stages.3.2.pwconv2.bias\]$"):
        load_convnext_weights(backbone, str(path))
    sd["stages.3.2.pwconv2.bias"] = torch.ones(3)
    torch.save(sd, path)
    with pytest.raises(ValueError, match=r"ConvNeXt-V2-Tiny: 1 mismatched \[stages.3.2.pwconv2.bias: checkpoint \(3,\) vs model \(768,\)\]$"):
        load_convnext_weights(backbone, str(path))
    assert all(torch.equal(v, before[k]) for k, v in backbone.state_dict().items())  # untouched
