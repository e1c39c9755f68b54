"""``build_model(cfg.model)``: the network of ``model.network``, built by its catalog entry.

``ppmstereo`` (the default) is the cascade of :mod:`ppmstereo.model`: PPMStereo, PPMStereo_VDA and
DynamicStereo are its presets. Table 1's peers register beside it under their own names
(``ppmstereo/spec/builtins.py``), each with its own options under ``model.options.<network>``.
Every network's public contract is the same (DESIGN §7): ``model(left, right, iters=N)`` on
(B, T, 3, H, W) images in [0, 255] returns an output whose ``.disparity`` is (B, T, 1, H, W).
"""

from __future__ import annotations

from typing import Any

from torch import nn

from ppmstereo.spec import catalog


def build_model(cfg: Any) -> nn.Module:
    """The network of ``cfg.network`` (``load_config(...).model``, checked at load) from its factory."""
    return catalog.load("network", cfg.get("network", "ppmstereo"))(cfg)


__all__ = ["build_model"]
