"""Correlation pyramid: peak at the true shift, reg == alt, tiny widths, shapes."""

import math

import pytest
import torch

from ppmstereo.correlation import Correlation1D


def _shifted_pair(d: int, width: int = 40, channels: int = 32):
    """Right features such that left pixel x matches right pixel x - d."""
    g = torch.Generator().manual_seed(0)
    f1 = torch.randn(2, channels, 3, width, generator=g)
    f2 = torch.zeros_like(f1)
    f2[..., : width - d] = f1[..., d:]  # f2[x'] = f1[x' + d]
    return f1, f2


@pytest.mark.parametrize("impl", ["reg", "alt"])
def test_peak_at_shift(impl):
    d, r = 3, 4
    f1, f2 = _shifted_pair(d)
    corr = Correlation1D(levels=4, radius=r, impl=impl)
    out0 = corr.build(f1, f2).lookup(torch.zeros(2, 1, 3, 40))
    level0 = out0[:, : 2 * r + 1, :, d + r : 40 - r]  # interior pixels
    # Tap j samples x + j; the match x - d is tap j = -d, channel r - d.
    assert (level0.argmax(dim=1) == r - d).all()
    # Looking up at the true disparity puts the peak at the centre tap.
    out = corr.build(f1, f2).lookup(torch.full((2, 1, 3, 40), float(d)))
    assert (out[:, : 2 * r + 1, :, d + r :].argmax(dim=1) == r).all()
    # Scaled by 1/sqrt(D): the peak equals |f1|^2 / sqrt(D).
    expected = (f1 * f1).sum(1) / math.sqrt(32)
    torch.testing.assert_close(out[:, r, :, d:], expected[..., d:], rtol=1e-5, atol=1e-5)


def test_fractional_lookup_interpolates_linearly():
    f1, f2 = _shifted_pair(0, width=16)
    corr = Correlation1D(levels=1, radius=0, impl="reg")
    vol = corr.build(f1, f2)
    a = vol.lookup(torch.full((2, 1, 3, 16), 2.0))
    b = vol.lookup(torch.full((2, 1, 3, 16), 3.0))
    mid = vol.lookup(torch.full((2, 1, 3, 16), 2.25))
    torch.testing.assert_close(mid[..., 4:], 0.75 * a[..., 4:] + 0.25 * b[..., 4:])
    # Out of the image (x - d < 0) reads zero.
    assert (vol.lookup(torch.full((2, 1, 3, 16), 100.0)) == 0).all()


def test_reg_equals_alt():
    g = torch.Generator().manual_seed(1)
    f1 = torch.randn(3, 24, 5, 37, generator=g)
    f2 = torch.randn(3, 24, 5, 37, generator=g)
    disp = torch.rand(3, 1, 5, 37, generator=g) * 50 - 5  # includes negative and out-of-range
    reg = Correlation1D(4, 4, "reg").build(f1, f2).lookup(disp)
    alt = Correlation1D(4, 4, "alt").build(f1, f2).lookup(disp)
    assert reg.shape == (3, 36, 5, 37)
    torch.testing.assert_close(reg, alt, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("impl", ["reg", "alt"])
@pytest.mark.parametrize("width", [1, 2, 3])
def test_tiny_widths_with_ceil(impl, width):
    f = torch.randn(1, 8, 2, width)
    vol = Correlation1D(4, 4, impl, pool="ceil").build(f, f.flip(-1))
    out = vol.lookup(torch.rand(1, 1, 2, width))
    assert out.shape == (1, 36, 2, width)
    assert torch.isfinite(out).all()
    assert out.abs().sum() > 0  # the pooled levels are not empty


def test_pyramid_widths_and_errors():
    f = torch.randn(1, 4, 1, 11)
    assert [v.shape[-1] for v in Correlation1D(4, 4, "reg").build(f, f).pyramid] == [11, 5, 2, 1]  # floor
    assert [v.shape[-1] for v in Correlation1D(4, 4, "reg", "ceil").build(f, f).pyramid] == [11, 6, 3, 2]
    # floor: the released arithmetic needs 2^(levels-1) columns; below, a clear error before any work
    assert Correlation1D(4, 4).min_width == 8 and Correlation1D(4, 4, pool="ceil").min_width == 1
    with pytest.raises(ValueError, match=r"feature width 7 is below 8.*pool='floor'.*model.corr.pool=ceil"):
        Correlation1D(4, 4, "alt").build(torch.randn(1, 4, 1, 7), torch.randn(1, 4, 1, 7))
    vol = Correlation1D(4, 4, "reg").build(torch.randn(1, 4, 1, 8), torch.randn(1, 4, 1, 8))
    assert [v.shape[-1] for v in vol.pyramid] == [8, 4, 2, 1]
    with pytest.raises(ValueError, match="impl"):
        Correlation1D(impl="cuda")
    with pytest.raises(ValueError, match="pool"):
        Correlation1D(pool="round")
    with pytest.raises(ValueError, match=r"\(1, 4, 1, 5\)"):
        Correlation1D().build(torch.randn(1, 4, 1, 5), torch.randn(1, 4, 1, 6))
    with pytest.raises(ValueError, match="disparity"):
        vol.lookup(torch.zeros(1, 1, 2, 8))


def test_floor_pools_like_the_release():
    """floor: the released ``avg_pool2d(corr, [1, 2], stride=[1, 2])``, last column of an odd width dropped."""
    x = torch.arange(7.0).view(1, 1, 1, 7)
    vol = Correlation1D(3, 0, "reg").build(torch.ones(1, 1, 1, 7), x)  # corr[x, x'] = x' (D = 1)
    assert vol.pyramid[1][0, 0, 0].tolist() == [0.5, 2.5, 4.5]  # column 6 dropped
    assert vol.pyramid[2][0, 0, 0].tolist() == [1.5]
    ceil = Correlation1D(3, 0, "reg", "ceil").build(torch.ones(1, 1, 1, 7), x)
    assert ceil.pyramid[1][0, 0, 0].tolist() == [0.5, 2.5, 4.5, 6.0]  # kept, averaged alone


@pytest.mark.parametrize("impl", ["reg", "alt"])
def test_floor_and_ceil_differ_exactly_where_w_is_not_a_multiple_of_128(impl):
    """Image widths W = 32 m: the 1/4 pyramid (8m, 4m, 2m, m) never goes odd, the 1/8 one
    (4m, 2m, m) when m is odd, the 1/16 one (2m, m, m/2) unless 4 | m."""
    g = torch.Generator().manual_seed(0)
    for width in range(128, 1024 + 1, 32):
        for stride in (4, 8, 16):
            w = width // stride
            f1, f2 = torch.randn(1, 4, 1, w, generator=g), torch.randn(1, 4, 1, w, generator=g)
            disp = torch.rand(1, 1, 1, w, generator=g) * 8 - 2  # taps reach the right border
            a = Correlation1D(4, 4, impl, "floor").build(f1, f2).lookup(disp)
            b = Correlation1D(4, 4, impl, "ceil").build(f1, f2).lookup(disp)
            odd_somewhere = any((w >> lvl) % 2 for lvl in range(3))  # a pooled level's input is odd
            assert odd_somewhere == {4: False, 8: width % 64 != 0, 16: width % 128 != 0}[stride]
            assert torch.equal(a, b) != odd_somewhere, (width, stride)
