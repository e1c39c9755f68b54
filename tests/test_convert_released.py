"""Reading released checkpoints: every layout and prefix, and one-line errors naming the file."""

import pytest
import torch

from ppmstereo.cli import UserError
from ppmstereo.convert.errors import ConversionError
from ppmstereo.convert.released import read_released_state_dict
from ppmstereo.weight_files import strip_common_prefixes

SD = {"fnet.conv1.weight": torch.ones(2, 3), "update_block16.aggregator.beta": torch.zeros(1)}


def _prefixed(prefix: str) -> dict:
    return {prefix + k: v for k, v in SD.items()}


@pytest.mark.parametrize("prefix", ["", "module.", "model.", "module.model.", "model.module."])
@pytest.mark.parametrize("layout", ["bare", "model", "state_dict"])
def test_layouts_and_prefixes(tmp_path, layout, prefix):
    state = _prefixed(prefix)
    raw = (
        state if layout == "bare" else {layout: state, "optimizer": {"lr": 1e-3}, "total_steps": 7}
    )
    path = tmp_path / "release.pth"
    torch.save(raw, path)
    got = read_released_state_dict(path)
    assert list(got) == list(SD)
    assert all(torch.equal(got[k], SD[k]) for k in SD)


def test_prefix_kept_unless_every_name_has_it():
    mixed = {"model.a": torch.zeros(1), "b": torch.zeros(1)}
    assert list(strip_common_prefixes(mixed)) == ["model.a", "b"]
    # a prefix that would leave an empty name is not a wrapper prefix
    assert list(strip_common_prefixes({"module.": torch.zeros(1)})) == ["module."]


def _one_line(exc_info) -> str:
    message = str(exc_info.value)
    assert "\n" not in message and isinstance(exc_info.value, UserError)
    return message


def test_missing_file(tmp_path):
    with pytest.raises(ConversionError) as exc:
        read_released_state_dict(tmp_path / "nope.pth")
    assert "not found" in _one_line(exc) and "nope.pth" in _one_line(exc)


@pytest.mark.parametrize("content", [b"", b"not a torch file at all" * 4])
def test_unreadable_file(tmp_path, content):
    path = tmp_path / "broken.pth"
    path.write_bytes(content)
    with pytest.raises(ConversionError) as exc:
        read_released_state_dict(path)
    assert "cannot read released checkpoint" in _one_line(exc) and "broken.pth" in _one_line(exc)


def test_truncated_file(tmp_path):
    path = tmp_path / "cut.pth"
    torch.save(SD, path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ConversionError) as exc:
        read_released_state_dict(path)
    assert "cut.pth" in _one_line(exc)


@pytest.mark.parametrize(
    "raw,needle",
    [
        (
            {"model": {"a": torch.zeros(1), "epoch": 3, "lr": 0.1}},
            "2 non-tensor entries [epoch, lr]",
        ),
        ([torch.zeros(1)], "holds list"),
        ({}, "an empty dict"),
        (torch.zeros(3), "holds Tensor"),
    ],
)
def test_non_tensor_content(tmp_path, raw, needle):
    path = tmp_path / "odd.pth"
    torch.save(raw, path)
    with pytest.raises(ConversionError) as exc:
        read_released_state_dict(path)
    assert needle in _one_line(exc) and "odd.pth" in _one_line(exc)
