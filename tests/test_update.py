"""Update block parts: motion encoder, 3-D separable GRU, heads, convex upsampling, attention."""

import pytest
import torch
import torch.nn.functional as F

from ppmstereo.update import (
    AxisGRU,
    ConfidenceHead,
    ConvexMask,
    CorrMixer,
    FlowHead3D,
    MotionEncoder,
    SeparableConvGRU3D,
    UpdateAttention,
    convex_upsample_2d,
    convex_upsample_3d,
    from_video,
    resize_flow,
    to_video,
)


def test_motion_encoder_appends_flow_and_carries_state():
    torch.manual_seed(0)
    enc = MotionEncoder(36, corr_dims=(16, 12), flow_dims=(8, 6), out_channels=12, state_dim=4,
                        context_dim=5, corr_mixer=True)
    flow, corr, inp = torch.randn(4, 2, 5, 7), torch.randn(4, 36, 5, 7), torch.randn(4, 5, 5, 7)
    out, state = enc(corr, flow, None, inp)
    assert out.shape == (4, 12, 5, 7) and state.shape == (4, 4, 5, 7)
    torch.testing.assert_close(out[:, -2:], flow)  # the 2-channel flow is appended, y included
    out2, state2 = enc(corr, flow, state, inp)
    assert not torch.equal(state2, state)  # the state is recurrent, not re-initialised
    plain = MotionEncoder(36, corr_dims=(16, 12), flow_dims=(8, 6), out_channels=12)
    out3, none = plain(corr, flow, None, inp)
    assert none is None and out3.shape == (4, 12, 5, 7) and plain.state_init is None
    finer = MotionEncoder(36, corr_dims=(16, 12), flow_dims=(8, 6), out_channels=12, state_dim=4,
                          context_dim=5, initialises_state=False)
    assert finer.state_init is None and finer(corr, flow, state, inp)[1].shape == state.shape
    with pytest.raises(ValueError, match="carried state"):
        finer(corr, flow, None, inp)
    with pytest.raises(ValueError, match="motion encoder"):
        plain(corr[:, :35], flow, None, inp)


def test_corr_mixer_is_the_documented_residual_chain():
    torch.manual_seed(0)
    mix = CorrMixer(6, 10, kernels=(1, 3))
    x = torch.randn(2, 6, 4, 5)
    y = F.gelu(x + mix.ffn_in(x))
    for conv in mix.depthwise:
        y = F.gelu(y + conv(y))
    y = mix.ffn_out(F.gelu(y + mix.pointwise(y)))
    torch.testing.assert_close(mix(x), y)
    assert mix.ffn_in[0].out_channels == 9  # expansion 1.5


def test_axis_gru_is_the_textbook_gru_for_1x1_kernels():
    torch.manual_seed(0)
    gru = AxisGRU("horizontal", 4, 3, (1,))
    h, x = torch.randn(2, 4, 3, 2, 2), torch.randn(2, 3, 3, 2, 2)
    hx = torch.cat([h, x], 1)
    z, r = torch.sigmoid(gru.z(hx)), torch.sigmoid(gru.r(hx))
    q = torch.tanh(gru.q(torch.cat([r * h, x], 1)))
    torch.testing.assert_close(gru(h, x), (1 - z) * h + z * q)
    two = AxisGRU("horizontal", 4, 3, (5, 3))
    assert isinstance(two.z, torch.nn.Sequential) and two.q.kernel_size == (1, 1, 3)


def _reference_gate(gate, hx):
    """A gate as the release computes it: F.conv3d on the concatenated [h, x] (GELU between)."""
    layers = list(gate) if isinstance(gate, torch.nn.Sequential) else [gate]
    y = hx
    for layer in layers:
        y = F.conv3d(y, layer.weight, layer.bias, padding=layer.padding) if hasattr(layer, "weight") else layer(y)
    return y


@pytest.mark.parametrize("axis,kernels", [("horizontal", (5, 3)), ("horizontal", (5,)), ("vertical", (3,)),
                                          ("temporal", (3,)), ("horizontal", (3, 3))])
def test_fused_gru_gates_equal_the_released_formula(axis, kernels):
    """One conv for the h-shares of z and r, one for the x-shares, a grouped one for two-layer
    second convs: the same as three separate gates on cat([h, x]) (F.conv3d, no shortcut)."""
    torch.manual_seed(0)
    gru = AxisGRU(axis, 4, 5, kernels)
    h, x = torch.randn(2, 4, 3, 5, 6), torch.randn(2, 5, 3, 5, 6)
    hx = torch.cat([h, x], 1)
    z, r = torch.sigmoid(_reference_gate(gru.z, hx)), torch.sigmoid(_reference_gate(gru.r, hx))
    q = torch.tanh(_reference_gate(gru.q, torch.cat([r * h, x], 1)))
    torch.testing.assert_close(gru(h, x), (1 - z) * h + z * q, rtol=1e-5, atol=1e-6)


def test_gru_receptive_field_per_axis():
    torch.manual_seed(0)
    gru = SeparableConvGRU3D(4, 3, horizontal=(3,), vertical=3, temporal=3)
    h, x = torch.randn(1, 4, 5, 6, 6), torch.randn(1, 3, 5, 6, 6)
    x2 = x.clone()
    x2[:, :, 0] += 1.0  # perturb frame 0
    d = (gru(h, x2) - gru(h, x)).abs().amax(dim=(0, 1, 3, 4))
    # One temporal pass of kernel 3: z, r reach t +- 1, q (a conv of r * h) t +- 2.
    assert d[1] > 0 and d[2] > 0 and (d[3:] == 0).all()
    assert gru(h[:, :, :1], x[:, :, :1]).shape == (1, 4, 1, 6, 6)  # T = 1: zero padding in time
    with pytest.raises(ValueError, match="GRU expects"):
        gru(h, x[:, :2])


def test_heads_shapes_and_ranges():
    torch.manual_seed(0)
    net = torch.randn(2, 6, 3, 4, 5)  # (B, C, T, h, w)
    assert FlowHead3D(6, 8)(net).shape == (2, 2, 3, 4, 5)
    assert ConvexMask(6, 8, 4, "convex2d")(net).shape == (2, 9 * 16, 3, 4, 5)
    assert ConvexMask(6, 8, 4, "convex3d")(net).shape == (2, 27 * 16, 3, 4, 5)
    u = ConfidenceHead(6, 5, 4)(torch.randn(2, 6, 3, 3), torch.randn(2, 5, 3, 3))
    assert u.shape == (2, 1, 3, 3) and (u > 0).all() and (u < 1).all()
    with pytest.raises(ValueError, match="upsample"):
        ConvexMask(6, 8, 4, "bilinear")


@pytest.mark.parametrize("temporal", [False, True])
def test_convex_upsampling(temporal):
    b, t, h, w, f = 1, 3, 5, 7, 4
    taps = 27 if temporal else 9
    up = convex_upsample_3d if temporal else convex_upsample_2d
    flow = torch.full((b, 2, t, h, w), 2.5)
    out = up(flow, torch.randn(b, taps * f * f, t, h, w), f)
    assert out.shape == (b, 2, t, f * h, f * w)
    # Away from the zero-padded borders a constant field upsamples to factor * constant.
    inner = out[:, :, 1:2 if temporal else 0:, f:-f, f:-f]
    torch.testing.assert_close(inner, torch.full_like(inner, 10.0))
    # A mask that puts all weight on the centre tap copies each coarse value to its f x f cell.
    mask = torch.full((b, taps, f * f, t, h, w), -1e4)
    mask[:, taps // 2] = 0
    flow = torch.randn(b, 2, t, h, w)
    out = up(flow, mask.view(b, -1, t, h, w), f)
    torch.testing.assert_close(out, f * flow.repeat_interleave(f, -1).repeat_interleave(f, -2))
    # A frame-major mask (ConvexMask's 2-D layout, a transposed view) gives the same result.
    m = torch.randn(b, taps * f * f, t, h, w)
    frame_major = m.transpose(1, 2).contiguous().transpose(1, 2)
    assert not frame_major.is_contiguous()
    torch.testing.assert_close(up(flow, frame_major, f), up(flow, m, f), rtol=0, atol=0)


def test_resize_flow_and_video_layout():
    x = torch.full((2, 2, 4, 6), 3.0)
    torch.testing.assert_close(resize_flow(x, (16, 24)), torch.full((2, 2, 16, 24), 12.0))
    torch.testing.assert_close(resize_flow(x, (2, 3)), torch.full((2, 2, 2, 3), 1.5))
    assert resize_flow(x, (4, 6)) is x
    y = torch.randn(6, 3, 2, 2)  # (B*T, C, h, w) with B = 2, T = 3
    v = to_video(y, 3)
    assert v.shape == (2, 3, 3, 2, 2) and torch.equal(v[1, :, 2], y[5])
    assert torch.equal(from_video(v), y)


def test_update_attention_mixes_frames_and_pixels():
    torch.manual_seed(0)
    att = UpdateAttention(8, heads=2)
    torch.nn.init.normal_(att.time_attn.fc.weight, std=0.1)  # zero-initialised output
    x = torch.randn(1, 8, 3, 2, 2)
    y = att(x)
    x2 = x.clone()
    x2[:, :, 0, 0, 0] += torch.randn(8)  # not a constant: LayerNorm would remove that
    d = (att(x2) - y).abs().amax(dim=1)[0]  # (T, h, w)
    assert d[1, 0, 0] > 0 and d[0, 1, 1] > 0  # other frames (time) and other pixels (space)


def test_gru_static_share_equals_the_full_input():
    """Precomputing the gates' share of a static leading input part changes nothing."""
    torch.manual_seed(0)
    for horizontal in ((3,), (5, 3)):
        gru = SeparableConvGRU3D(4, 6, horizontal=horizontal, vertical=3, temporal=3)
        h, x = torch.randn(1, 4, 3, 5, 6), torch.randn(1, 6, 3, 5, 6)
        full = gru(h, x)
        split = gru(h, x[:, 2:], gru.static_share(x[:, :2]), static_channels=2)
        torch.testing.assert_close(split, full, rtol=1e-5, atol=1e-6)
        with pytest.raises(ValueError, match="GRU expects"):
            gru(h, x[:, 2:])


@pytest.mark.parametrize("kernel", [(1, 1, 5), (1, 5, 1), (5, 1, 1), (3, 3, 3), (1, 1, 1), (3, 1, 3)])
def test_conv3d_through_2d_convs_equals_conv3d(kernel):
    from ppmstereo.update.conv3d import conv3d

    torch.manual_seed(0)
    x = torch.randn(2, 4, 3, 5, 6)
    w, b = torch.randn(7, 4, *kernel), torch.randn(7)
    pad = tuple(k // 2 for k in kernel)
    torch.testing.assert_close(conv3d(x, w, b, pad), F.conv3d(x, w, b, padding=pad), rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(conv3d(x, w, None, pad), F.conv3d(x, w, None, padding=pad), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("kernel", [(1, 1, 1), (1, 1, 3), (3, 3, 3)])
def test_conv3d_through_2d_convs_has_conv3d_gradients(kernel):
    """Training goes through the shortcut: its input, weight and bias gradients are F.conv3d's."""
    from ppmstereo.update.conv3d import conv3d

    torch.manual_seed(1)
    x = torch.randn(2, 4, 3, 5, 6)
    w, b = torch.randn(9, 4, *kernel), torch.randn(9)
    pad = tuple(k // 2 for k in kernel)
    grads = []
    for fn in (lambda *a: conv3d(*a, pad), lambda *a: F.conv3d(*a, padding=pad)):
        leaves = [t.clone().requires_grad_(True) for t in (x, w, b)]
        (fn(*leaves) * torch.linspace(-1, 1, 9).view(1, 9, 1, 1, 1)).sum().backward()
        grads.append([t.grad for t in leaves])
    for ours, ref in zip(*grads):
        torch.testing.assert_close(ours, ref, rtol=1e-5, atol=1e-4)
