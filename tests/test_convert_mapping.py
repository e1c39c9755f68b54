"""The name-mapping engine on a toy spec and a toy module: every key once, one-line errors."""

import pytest
import torch
from torch import nn

from ppmstereo.convert.errors import ConversionError
from ppmstereo.convert.manifest import Manifest, TensorEntry
from ppmstereo.convert.mapping import (
    MappingSpec,
    Rule,
    Unused,
    check_spec,
    convert_state_dict,
    plan_conversion,
)


class Toy(nn.Module):
    """Our side: renamed modules, a fused z/r conv, a 1x1 conv where the release has a Linear."""

    def __init__(self) -> None:
        super().__init__()
        self.encoder = nn.Conv2d(3, 4, 3)
        self.update = nn.Module()
        self.update.zr = nn.Conv2d(4, 4, 1, bias=False)
        self.head = nn.Module()
        self.head.proj = nn.Conv2d(4, 5, 1, bias=False)
        self.register_buffer("norm_mean", torch.zeros(4))


SPEC = MappingSpec(
    name="toy",
    rules=(
        Rule(r"enc\.conv\.(weight|bias)", r"encoder.\1"),
        Rule(r"gru\.convz\.weight", "update.zr.weight", part=0),
        Rule(r"gru\.convr\.weight", "update.zr.weight", part=1),
        Rule(r"head\.fc\.weight", "head.proj.weight", transform=lambda w: w[:, :, None, None]),
        Rule(r"stats\.(\w+)", r"norm_\1"),
    ),
    unused=(Unused("cls.weight", "classification head, never applied by the toy release"),),
)

SHAPES = {
    "enc.conv.weight": (4, 3, 3, 3),
    "enc.conv.bias": (4,),
    "gru.convz.weight": (2, 4, 1, 1),
    "gru.convr.weight": (2, 4, 1, 1),
    "head.fc.weight": (5, 4),
    "stats.mean": (4,),
    "cls.weight": (10, 4),
}


def _released(**changes) -> dict:
    g = torch.Generator().manual_seed(0)
    sd = {name: torch.randn(shape, generator=g) for name, shape in SHAPES.items()}
    for name, value in changes.items():
        name = name.replace("__", ".")
        if value is None:
            sd.pop(name)
        else:
            sd[name] = value
    return sd


def _error(released, spec=SPEC, target=None) -> str:
    with pytest.raises(ConversionError) as exc:
        convert_state_dict(released, spec, target if target is not None else Toy().state_dict())
    message = str(exc.value)
    assert "\n" not in message and message.startswith("cannot convert with spec toy: ")
    return message


def test_every_key_used_once_and_loads_strictly():
    released = _released()
    out = convert_state_dict(released, SPEC, Toy().state_dict())
    model = Toy()
    model.load_state_dict(out, strict=True)
    assert list(out) == list(Toy().state_dict())
    assert torch.equal(model.encoder.weight, released["enc.conv.weight"])
    assert torch.equal(
        model.update.zr.weight,
        torch.cat([released["gru.convz.weight"], released["gru.convr.weight"]]),
    )
    assert torch.equal(model.head.proj.weight[:, :, 0, 0], released["head.fc.weight"])
    assert torch.equal(model.norm_mean, released["stats.mean"])


def test_plan_lists_sources_and_dropped():
    plan = plan_conversion(_released(), SPEC, Toy().state_dict())
    assert plan.dropped == ("cls.weight",)
    assert [s.released for s in plan.targets["update.zr.weight"]] == [
        "gru.convz.weight",
        "gru.convr.weight",
    ]
    mapping = plan.released_to_ours
    assert len(mapping) == len(SHAPES) - 1 and mapping["head.fc.weight"] == "head.proj.weight"
    assert plan.summary() == "7 released tensors: 6 mapped onto 5 of ours, 1 dropped as unused"


def test_parts_concatenate_in_part_order_not_file_order():
    released = _released()
    reordered = {k: released[k] for k in reversed(list(released))}
    out = convert_state_dict(reordered, SPEC, Toy().state_dict())
    assert torch.equal(out["update.zr.weight"][:2], released["gru.convz.weight"])


def test_dtype_follows_the_target():
    released = {k: v.half() for k, v in _released().items()}
    out = convert_state_dict(released, SPEC, Toy().state_dict())
    assert all(v.dtype == torch.float32 for v in out.values())


def test_first_matching_rule_wins():
    spec = MappingSpec("toy", rules=(Rule(r"a\.weight", "x.weight"), Rule(r"a\.(.*)", r"y.\1")))
    plan = plan_conversion(["a.weight", "a.bias"], spec, ["x.weight", "y.bias"])
    assert plan.released_to_ours == {"a.weight": "x.weight", "a.bias": "y.bias"}


def test_released_key_matching_no_rule():
    message = _error(_released(extra__bias=torch.zeros(4)))
    assert "1 released tensors match no rule [extra.bias]" in message


def test_rule_naming_a_tensor_we_lack():
    spec = MappingSpec(
        "toy",
        rules=(Rule(r"enc\.conv\.(weight|bias)", r"encoder.conv.\1"), *SPEC.rules[1:]),
        unused=SPEC.unused,
    )
    message = _error(_released(), spec)
    assert (
        "2 rules name tensors our model lacks [enc.conv.weight -> encoder.conv.weight, enc.conv.bias -> encoder.conv.bias]"
        in message
    )
    assert "2 targets never filled [encoder.weight, encoder.bias]" in message


def test_two_released_keys_on_one_target():
    spec = MappingSpec(
        "toy",
        rules=(Rule(r"enc\.conv2?\.weight", "encoder.weight"), *SPEC.rules),
        unused=SPEC.unused,
    )
    message = _error(_released(enc__conv2__weight=torch.zeros(4, 3, 3, 3)), spec)
    assert (
        "1 targets filled more than once [encoder.weight <- enc.conv.weight, enc.conv2.weight]"
        in message
    )


def test_target_never_filled():
    message = _error(_released(enc__conv__bias=None))
    assert "1 targets never filled [encoder.bias]" in message and "match no rule" not in message


def test_unused_entry_absent_from_the_file():
    message = _error(_released(cls__weight=None))
    assert "1 unused entries absent from the released file [cls.weight]" in message


def test_shape_mismatch():
    message = _error(_released(enc__conv__bias=torch.zeros(5), head__fc__weight=torch.zeros(5, 3)))
    assert "2 shapes differ [" in message
    assert "encoder.bias <- enc.conv.bias: (5,) vs ours (4,)" in message
    assert "head.proj.weight <- head.fc.weight: (5, 3, 1, 1) vs ours (5, 4, 1, 1)" in message


def test_fused_parts_duplicated():
    rules = tuple(Rule(r.pattern, r.replacement, part=0) if r.part == 1 else r for r in SPEC.rules)
    message = _error(_released(), MappingSpec("toy", rules=rules, unused=SPEC.unused))
    assert (
        "fused targets without parts 0..n-1 [update.zr.weight <- gru.convz.weight, gru.convr.weight (parts [0, 0])]"
        in message
    )


def test_failing_transform_names_the_key():
    rules = (
        *SPEC.rules[:3],
        Rule(r"head\.fc\.weight", "head.proj.weight", transform=lambda w: w.view(7, -1)),
        *SPEC.rules[4:],
    )
    message = _error(_released(), MappingSpec("toy", rules=rules, unused=SPEC.unused))
    assert "transform of rule" in message and "head.fc.weight (5, 4) -> head.proj.weight" in message


def test_unfusable_parts_name_the_keys():
    message = _error(_released(gru__convr__weight=torch.zeros(2, 3, 1, 1)))
    assert (
        "cannot fuse gru.convz.weight (2, 4, 1, 1), gru.convr.weight (2, 3, 1, 1) into update.zr.weight"
        in message
    )


def test_every_kind_in_one_line_and_long_lists_truncated():
    extras = {f"junk{i}__weight": torch.zeros(1) for i in range(8)}
    message = _error(_released(cls__weight=None, **extras))
    assert (
        "8 released tensors match no rule [junk0.weight, junk1.weight, junk2.weight, junk3.weight, junk4.weight, ... (8 in all)]"
        in message
    )
    assert "; 1 unused entries absent" in message


def test_check_spec_against_a_manifest_without_weights():
    manifest = Manifest(
        "toy release", tuple(TensorEntry(n, s, "float32") for n, s in SHAPES.items())
    )
    plan = check_spec(manifest, SPEC, Toy().state_dict())
    assert plan.dropped == ("cls.weight",) and len(plan.targets) == 5
    shapes = {k: tuple(v.shape) for k, v in Toy().state_dict().items()}
    assert check_spec(manifest, SPEC, shapes).released_to_ours == plan.released_to_ours
    shapes["encoder.weight"] = (4, 3, 5, 5)
    with pytest.raises(
        ConversionError, match=r"1 shapes differ \[encoder.weight <- enc.conv.weight"
    ):
        check_spec(manifest, SPEC, shapes)
    empty = MappingSpec("empty", unused=SPEC.unused)
    with pytest.raises(
        ConversionError, match=r"6 released tensors match no rule .*5 targets never filled"
    ):
        check_spec(manifest, empty, shapes)


def test_spec_validation():
    with pytest.raises(ValueError, match="not a valid regex"):
        Rule(r"enc\.(", "x")
    with pytest.raises(ValueError, match="needs a reason"):
        Unused("cls.weight", "  ")
    with pytest.raises(ValueError, match="listed twice"):
        MappingSpec("toy", unused=(Unused("a", "why"), Unused("a", "why")))
