"""Every model preset with memory starts as the no-memory baseline: the read-out gain is 0.

``F_agg = F_cost + alpha * readout`` (paper §3.6; ``AttentionMemory.alpha`` in
``ppmstereo/memory/readout.py``, released as ``beta = zeros(1)``). The gain is found by that
documented attribute name on the built model, so the test holds for any module layout.
"""

from pathlib import Path

import pytest
import torch
from torch import nn

from ppmstereo.config import load_config
from ppmstereo.networks import build_model

PRESETS = sorted((Path(__file__).resolve().parents[1] / "configs" / "model").glob("*.yaml"))
MEMORY_PRESETS = [p for p in PRESETS if load_config(str(p)).model.memory.policy != "none"]


def readout_gains(model: nn.Module) -> dict[str, nn.Parameter]:
    """Every ``alpha`` parameter of the model, by module name."""
    return {
        name: module.alpha
        for name, module in model.named_modules()
        if isinstance(getattr(module, "alpha", None), nn.Parameter)
    }


def test_there_are_presets_with_memory():
    assert {"ppmstereo", "ppmstereo_official", "ppmstereo_tiny"} <= {p.stem for p in MEMORY_PRESETS}


@pytest.mark.parametrize("preset", MEMORY_PRESETS, ids=lambda p: p.stem)
def test_readout_gain_is_exactly_zero_at_init(preset):
    """Catches alpha initialised at anything but 0 (e.g. 0.01), and a preset that lost its gain."""
    torch.manual_seed(0)
    gains = readout_gains(build_model(load_config(str(preset)).model))
    assert gains, f"{preset.name}: no read-out gain `alpha` found"
    for name, alpha in gains.items():
        assert alpha.requires_grad, name
        assert bool((alpha.detach() == 0).all()), f"{preset.name}: {name}.alpha = {alpha.tolist()}"
