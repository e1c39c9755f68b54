"""ppmstereo/runtime.py: CPU denormal flushing (on inside the block, PyTorch's default after), device
resolution and the autocast modes."""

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


@pytest.mark.skipif(not _supported(), reason="this CPU cannot flush denormals (not x86 with SSE3)")
def test_flushes_on_every_compute_thread():
    """An elementwise op over 1M floats is split across PyTorch's threads: flushing the main
    thread alone leaves the other threads' share denormal (half of it at 2 threads)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        x = torch.full((1 << 20,), 1e-39)  # float32 denormals
        assert int((x * 1.5).count_nonzero()) == x.numel()
        with flush_denormals():
            assert int((x * 1.5).count_nonzero()) == 0
            torch.set_num_threads(3)  # a thread created inside the block inherits the flags
            assert int((x * 1.5).count_nonzero()) == 0
        assert int((x * 1.5).count_nonzero()) == x.numel()
    finally:
        torch.set_num_threads(threads)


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


def test_device_resolution_names_the_option():
    from ppmstereo.errors import UserError
    from ppmstereo.runtime import resolve_device

    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    with pytest.raises(UserError, match=r"train\.device='gpu0' is not a device"):
        resolve_device("gpu0", option="train.device")
    with pytest.raises(UserError, match=r"--device='meta'"):
        resolve_device("meta", option="--device")
    if not torch.cuda.is_available():
        with pytest.raises(UserError, match=r"eval\.device=cuda:1 but CUDA is not available; use eval\.device=cpu"):
            resolve_device("cuda:1", option="eval.device")


def test_autocast_modes():
    from ppmstereo.errors import UserError
    from ppmstereo.runtime import autocast

    x = torch.randn(4, 4)
    with autocast(torch.device("cpu"), "none"):
        assert (x @ x).dtype == torch.float32
    with autocast(torch.device("cpu"), "bf16"):
        assert (x @ x).dtype == torch.bfloat16
    with pytest.raises(UserError, match="eval.amp=fp16 needs a CUDA device"):
        autocast(torch.device("cpu"), "fp16", option="eval.amp")
    with pytest.raises(UserError, match=r"eval\.amp must be one of"):
        autocast(torch.device("cpu"), "fp8", option="eval.amp")


def test_tf32_only_on_cuda():
    from ppmstereo.runtime import set_tf32

    before = torch.backends.cuda.matmul.allow_tf32
    try:
        assert set_tf32(torch.device("cpu"), True) is False
        assert torch.backends.cuda.matmul.allow_tf32 == before  # CPU: untouched
        assert set_tf32(torch.device("cuda"), True) is True  # the flag is settable without a GPU
        assert torch.backends.cuda.matmul.allow_tf32 is True
        assert set_tf32(torch.device("cuda"), False) is False
        assert torch.backends.cuda.matmul.allow_tf32 is False
    finally:
        torch.backends.cuda.matmul.allow_tf32 = before
