"""CPU denormal flushing (ppmstereo/runtime.py): on inside the block, PyTorch's default after."""

import pytest
import torch

from ppmstereo.config import load_config
from ppmstereo.runtime import flush_denormals

TINY = 1e-320  # a float64 denormal


def _supported() -> bool:
    ok = torch.set_flush_denormal(True)
    torch.set_flush_denormal(False)
    return ok


@pytest.mark.skipif(not _supported(), reason="this CPU cannot flush denormals (not x86 with SSE3)")
def test_flushes_inside_and_restores_after():
    assert torch.tensor([TINY], dtype=torch.float64).item() != 0.0
    with flush_denormals() as active:
        assert active
        assert torch.tensor([TINY], dtype=torch.float64).item() == 0.0
        assert (torch.tensor([1e-300], dtype=torch.float64) * 1e-20).item() == 0.0
    assert torch.tensor([TINY], dtype=torch.float64).item() != 0.0


@pytest.mark.skipif(not _supported(), reason="this CPU cannot flush denormals (not x86 with SSE3)")
def test_nested_block_keeps_the_outer_one_flushing():
    with flush_denormals():
        with flush_denormals():
            pass
        assert torch.tensor([TINY], dtype=torch.float64).item() == 0.0
    assert torch.tensor([TINY], dtype=torch.float64).item() != 0.0


def test_disabled_leaves_denormals_alone():
    with flush_denormals(False) as active:
        assert not active
        assert torch.tensor([TINY], dtype=torch.float64).item() != 0.0


def test_restored_after_an_error():
    with pytest.raises(RuntimeError):
        with flush_denormals():
            raise RuntimeError("boom")
    assert torch.tensor([TINY], dtype=torch.float64).item() != 0.0


def test_config_keys_default_on():
    cfg = load_config("configs/train/synthetic.yaml")
    assert cfg.train.flush_denormal is True and cfg.eval.flush_denormal is True
