"""The per-frame baselines beside the model: SGBM fair and plain (OpenCV, ``sgbm.py``) and the
all-zero prediction, as predictors of the evaluation's one loop, and every method's table label."""

from __future__ import annotations

from typing import Any

import torch

from ppmstereo.evaluation.inference import Predictor
from ppmstereo.evaluation.sgbm import SGBMBaseline


BASELINES = ("sgbm", "sgbm_plain")


METHOD_LABELS = {
    "model": "model",  # a checkpoint's own label comes from ppmstereo.model_loading.checkpoint_label
    "sgbm": "SGBM (fair)",
    "sgbm_plain": "SGBM (plain)",
    "zero": "zero prediction",
}


def build_baseline(method: str, ev: Any) -> Predictor:
    """The predictor of a baseline ``method`` (``sgbm``, ``sgbm_plain``, ``zero``) from ``cfg.eval``."""
    if method in BASELINES:
        return SGBMBaseline(
            num_disparities=ev.sgbm_num_disparities,
            block_size=ev.sgbm_block_size,
            fair=method == "sgbm",
        )
    if method == "zero":
        return lambda left, right: torch.zeros(
            left.shape[0], 1, *left.shape[-2:], dtype=torch.float32, device=left.device
        )
    raise ValueError(f"{method!r} is not a baseline; baselines: {', '.join((*BASELINES, 'zero'))}")


__all__ = ["BASELINES", "METHOD_LABELS", "build_baseline"]
