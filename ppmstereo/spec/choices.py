"""Every config key that takes one of a fixed set of names, and its names: one table, read once.

The keys whose names are open (a plug-in may add one: networks, encoders, context encoders,
memory policies, datasets) are the catalog's (``ppmstereo/spec/catalog.py``); these are closed.
:func:`ppmstereo.spec.loader.load_config` checks a config against :data:`CHOICES` when it loads
(and a checkpoint's stored config when it is read), naming the key and the allowed values, so the
builders can trust what they are given. The modules that implement a choice import its names
from here. Values are plain strings (checkpoints are read with ``weights_only=True``, which
refuses Enum members). A leaf module: it imports nothing of ours.
"""

from __future__ import annotations

from typing import Any, Iterator

NORMS = ("instance", "batch", "group", "none")
VDA_TAPS = ("rn", "paths")  # the readings of ppmstereo/backbones/vda/model.py
VDA_NORMALIZE = ("none", "imagenet")
CORR_IMPLS = ("reg", "alt")
CORR_POOLS = ("floor", "ceil")
MASK_KINDS = ("convex2d", "convex3d")
HANDOFFS = ("released", "consistent")
# PPM's variant terms (paper §3.6, the released code's ``official`` forms); ``none`` = the term off
SIMILARITIES = ("paper", "official", "none")
REDUNDANCIES = ("paper", "official", "none")
WEIGHT_MODES = ("sum", "mean", "none")
PE_KINDS = ("learned", "sinusoid", "none")
SOFTMAX_SCALES = ("sqrt", "official")
QK_INITS = ("default", "tied")
V_INITS = ("default", "identity")
READOUT_DTYPES = ("auto", "bf16")
RESUME_MISMATCH = ("refuse", "allow")  # train.resume_mismatch (ppmstereo/training/resume_check.py)
GAMMA_MODES = ("paper", "official")
CONF_GAMMA_MODES = ("same", *GAMMA_MODES)  # the confidence term's decay: same = loss.gamma_mode's
CONF_TARGETS = ("paper", "official")
POOLINGS = ("mean", "per_frame")
ERASER_VIEWS = ("right", "both")
ERASER_FILLS = ("image_mean", "first_left_mean")
EVAL_WINDOWS = ("first", "tiled")
ON_ERROR = ("raise", "replace")
AMP_MODES = ("none", "bf16", "fp16")
VAL_AMP_MODES = ("auto",) + AMP_MODES
METHODS = ("model", "sgbm", "sgbm_plain", "zero")
WINDOW_MODES = ("released", "single_at_kernel")
TEPE_MODES = ("signed", "abs", "both")
INFERENCE_MODES = ("windowed", "streaming")

#: config key -> allowed values (``[]`` = every entry of a list of dataset specs)
CHOICES: dict[str, tuple[str, ...]] = {
    "model.encoder.vda.taps": VDA_TAPS,
    "model.encoder.vda.normalize": VDA_NORMALIZE,
    "model.encoder.norm": NORMS,
    "model.context.norm": NORMS,
    "model.corr.impl": CORR_IMPLS,
    "model.corr.pool": CORR_POOLS,
    "model.update.upsample": MASK_KINDS,
    "model.handoff": HANDOFFS,
    "model.memory.options.ppm.similarity": SIMILARITIES,
    "model.memory.options.ppm.redundancy": REDUNDANCIES,
    "model.memory.weights": WEIGHT_MODES,
    "model.memory.pe": PE_KINDS,
    "model.memory.softmax_scale": SOFTMAX_SCALES,
    "model.memory.qk_init": QK_INITS,
    "model.memory.v_init": V_INITS,
    "model.memory.readout_dtype": READOUT_DTYPES,
    "loss.gamma_mode": GAMMA_MODES,
    "loss.conf_gamma_mode": CONF_GAMMA_MODES,
    "loss.conf_target": CONF_TARGETS,
    "loss.pooling": POOLINGS,
    "data.augment.eraser_views": ERASER_VIEWS,
    "data.augment.eraser_fill": ERASER_FILLS,
    "data.on_error": ON_ERROR,
    "data.train[].windows": EVAL_WINDOWS,
    "data.val[].windows": EVAL_WINDOWS,
    "data.test[].windows": EVAL_WINDOWS,
    "train.amp": AMP_MODES,
    "train.val_amp": VAL_AMP_MODES,
    "train.resume_mismatch": RESUME_MISMATCH,
    "eval.method": METHODS,
    "eval.windows": WINDOW_MODES,
    "eval.amp": AMP_MODES,
    "eval.tepe": TEPE_MODES,
    "eval.inference": INFERENCE_MODES,
}


def _values(cfg: Any, key: str) -> Iterator[tuple[str, Any]]:
    """``(full key, value)`` of ``key`` in ``cfg`` (a nested mapping); lists expand at ``[]``."""
    head, _, rest = key.partition(".")
    if head.endswith("[]"):
        for i, item in enumerate(cfg.get(head[:-2]) or []):
            for sub, value in _values(item, rest):
                yield f"{head[:-2]}[{i}].{sub}", value
        return
    if head not in cfg:
        return
    if not rest:
        yield head, cfg[head]
        return
    for sub, value in _values(cfg[head], rest):
        yield f"{head}.{sub}", value


class ChoiceError(ValueError):
    """A config value outside its choices; ``key`` is the full key (e.g. ``data.train[0].windows``)."""

    def __init__(self, key: str, message: str) -> None:
        super().__init__(message)
        self.key = key


def check_choices(cfg: Any) -> None:
    """Raise :class:`ChoiceError` naming the first key whose value is not one of its allowed names."""
    for key, allowed in CHOICES.items():
        for name, value in _values(cfg, key):
            if value not in allowed:
                raise ChoiceError(name, f"{name} must be one of {', '.join(allowed)}; got {value!r}")


__all__ = ["CHOICES", "ChoiceError", "check_choices"]
