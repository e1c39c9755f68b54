"""Rule-made weights: each case of the equivalence rule, by hand, plus determinism and seeding."""

import math
import zlib

import torch

from ppmstereo.convert.manifest import Manifest, TensorEntry, packaged_manifest
from ppmstereo.convert.rule_weights import (
    SEED_STRIDE,
    rule_state_dict,
    rule_tensor,
    save_rule_checkpoint,
)


def _u(name: str, shape, seed: int = 0) -> torch.Tensor:
    """The rule's U(-1, 1) draw, written out independently of the module."""
    g = torch.Generator().manual_seed(zlib.crc32(name.encode()) + 1000003 * seed)
    return torch.rand(shape, generator=g, dtype=torch.float64) * 2 - 1


def test_one_element_is_half_whatever_the_name():
    for name, shape in [
        ("update_block16.aggregator.beta", (1,)),
        ("x.weight", (1, 1, 1)),
        ("s", ()),
    ]:
        value = rule_tensor(name, shape)
        assert value.shape == shape and value.dtype == torch.float32 and torch.all(value == 0.5)


def test_running_stats():
    assert torch.equal(rule_tensor("bn.running_var", (4,)), torch.ones(4))
    assert torch.equal(rule_tensor("bn.running_mean", (4,)), torch.zeros(4))


def test_weight_2d_and_more_is_u_over_sqrt_fan_in():
    name, shape = "fnet.conv1.weight", (64, 3, 7, 7)
    value = rule_tensor(name, shape)
    expected = (_u(name, shape) / math.sqrt(3 * 7 * 7)).float()
    assert value.dtype == torch.float32 and torch.equal(value, expected)
    bound = 1 / math.sqrt(147)
    assert value.abs().max() <= bound and value.abs().max() > 0.9 * bound
    linear = rule_tensor("head.weight", (5, 10))
    assert torch.equal(linear, (_u("head.weight", (5, 10)) / math.sqrt(10)).float())


def test_weight_1d_is_one_plus_tenth_u():
    value = rule_tensor("norm.weight", (16,))
    assert torch.equal(value, (1 + 0.1 * _u("norm.weight", (16,))).float())
    assert ((value - 1).abs() <= 0.1).all()


def test_everything_else_is_tenth_u():
    for name, shape in [
        ("conv.bias", (8,)),
        ("time_embed", (1, 5, 256)),
        ("grn.gamma", (1, 1, 1, 4)),
    ]:
        assert torch.equal(rule_tensor(name, shape), (0.1 * _u(name, shape)).float())


def test_crc32_seeding_and_seed_stride():
    assert SEED_STRIDE == 1000003
    a = rule_tensor("layer.bias", (32,))
    assert torch.equal(a, rule_tensor("layer.bias", (32,)))  # deterministic
    assert not torch.equal(a, rule_tensor("layer2.bias", (32,)))  # the name seeds it
    seeded = rule_tensor("layer.bias", (32,), seed=3)
    assert torch.equal(seeded, (0.1 * _u("layer.bias", (32,), seed=3)).float())
    assert not torch.equal(a, seeded)


def test_state_dict_follows_manifest_order_and_shapes(tmp_path):
    manifest = Manifest(
        "toy", (TensorEntry("b.weight", (3, 2), "float32"), TensorEntry("a.bias", (3,), "float32"))
    )
    sd = rule_state_dict(manifest)
    assert list(sd) == ["b.weight", "a.bias"] and sd["b.weight"].shape == (3, 2)
    path = save_rule_checkpoint(manifest, tmp_path / "rule.pth")
    loaded = torch.load(path, weights_only=True)
    assert set(loaded) == {"model"} and torch.equal(loaded["model"]["a.bias"], sd["a.bias"])


def test_rule_on_real_manifest_entries():
    manifest = packaged_manifest("ppmstereo_official")
    part = Manifest(manifest.source, manifest.tensors[:12])
    sd = rule_state_dict(part)
    assert [(k, tuple(v.shape)) for k, v in sd.items()] == [(t.name, t.shape) for t in part.tensors]
    assert all(torch.isfinite(v).all() and v.dtype == torch.float32 for v in sd.values())
