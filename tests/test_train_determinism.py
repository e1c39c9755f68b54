"""CPU training always runs PyTorch's deterministic algorithms, and puts the setting back after.

At more than one thread the backward of advanced indexing (``index_put_`` with accumulation, e.g.
the memory read-out's gather of the picked frames) otherwise adds with parallel atomics, in an
order that changes from run to run. ``tests/test_train_resume.py`` checks the outcome end to end
at 2 threads; this test checks the setting itself, whatever ops the model uses.
"""

import torch

from ppmstereo.config import load_config
from ppmstereo.training.determinism import configure_determinism, restore_determinism


def test_cpu_training_uses_deterministic_algorithms_and_restores_them():
    before = (torch.are_deterministic_algorithms_enabled(), torch.backends.cudnn.benchmark)
    for flag in ("false", "true"):
        cfg = load_config(None, [f"train.deterministic={flag}"])
        previous = configure_determinism(cfg, torch.device("cpu"))
        try:
            assert torch.are_deterministic_algorithms_enabled(), flag
            assert not torch.backends.cudnn.benchmark
        finally:
            restore_determinism(previous)
        assert (torch.are_deterministic_algorithms_enabled(), torch.backends.cudnn.benchmark) == before

