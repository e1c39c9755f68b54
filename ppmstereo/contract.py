"""The contract every network of the catalog meets (``model.network``; docs/architecture.md).

``model(left, right, iters=N)`` on (B, T, 3, H, W) images in [0, 255], H and W multiples of
:data:`DIVISOR`, returns an output whose ``.disparity`` is (B, T, 1, H, W), the signed disparity
in the positive convention at input resolution. Other sizes go through the evaluator's padding
(``ppmstereo.evaluation.inference.InputPadder``), which pads to :data:`DIVISOR`. A leaf module.
"""

#: H and W of a network's input must be multiples of this: PPMStereo's ConvNeXt context has a
#: 1/32 level and its 1/16 features are pooled by 2 once more
DIVISOR = 32

__all__ = ["DIVISOR"]
