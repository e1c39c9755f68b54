"""Training refuses a frozen part without weights (the ConvNeXt context), asked of the modules."""

import pytest
import torch
from torch import nn

from ppmstereo.backbones.convnext_v2 import ConvNeXtFPNContext, ConvNeXtV2
from ppmstereo.errors import UserError
from ppmstereo.training.loop import check_frozen_weights


class _Frozen(nn.Module):
    def __init__(self, loaded: bool) -> None:
        super().__init__()
        self.loaded = loaded

    def frozen_weights_missing(self):
        return None if self.loaded else "give me weights"


def test_any_module_can_declare_missing_frozen_weights():
    check_frozen_weights(nn.Sequential(nn.Linear(2, 2), _Frozen(True)))
    with pytest.raises(UserError, match=r"1: give me weights"):
        check_frozen_weights(nn.Sequential(nn.Linear(2, 2), _Frozen(False)))


def test_convnext_context_without_weights_is_refused(tmp_path):
    from ppmstereo.backbones.convnext_v2 import build_convnext_context

    bare = ConvNeXtFPNContext(ConvNeXtV2(), 64)
    assert "model.context.weights" in bare.frozen_weights_missing()
    with pytest.raises(UserError, match="context: the frozen ConvNeXt"):
        check_frozen_weights(nn.ModuleDict({"context": bare}))
    path = tmp_path / "convnext.pt"
    torch.save(ConvNeXtV2().state_dict(), path)
    loaded = build_convnext_context(str(path), 64)
    assert loaded.frozen_weights_missing() is None
