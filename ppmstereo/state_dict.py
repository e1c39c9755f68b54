"""State-dict helpers: unwrap DDP / compile wrappers, compare keys and shapes, report them.

A leaf module (torch only), so that checkpoints, the converter and the modules that load weights of
their own (the ConvNeXt context) share one comparison without importing each other.
"""

from __future__ import annotations

from typing import Any, Iterable, Mapping

from torch import nn

# Prefixes added by wrappers: DistributedDataParallel ("module.") and torch.compile ("_orig_mod.").
_WRAPPER_PREFIXES = ("module.", "_orig_mod.")

# How many keys an error message shows of each kind before it only counts the rest.
KEYS_SHOWN = 5


def unwrap_model(model: nn.Module) -> nn.Module:
    """The bare model under DistributedDataParallel and/or torch.compile wrappers."""
    while True:
        if hasattr(model, "module") and isinstance(model.module, nn.Module):
            model = model.module
        elif hasattr(model, "_orig_mod") and isinstance(model._orig_mod, nn.Module):
            model = model._orig_mod
        else:
            return model


def strip_wrapper_prefixes(state: Mapping[str, Any]) -> dict:
    """Drop DDP/compile prefixes so weights saved from a wrapped model load into a bare one."""
    out = {}
    for key, value in state.items():
        changed = True
        while changed:
            changed = False
            for prefix in _WRAPPER_PREFIXES:
                if key.startswith(prefix):
                    key, changed = key[len(prefix) :], True
        out[key] = value
    return out


def compare_state_dict(model: nn.Module, state: Mapping[str, Any]) -> dict[str, list[str]]:
    """Keys of ``state`` missing from / unexpected by ``model``, and keys with other shapes."""
    own = model.state_dict()
    mismatched = [
        f"{k}: checkpoint {tuple(v.shape)} vs model {tuple(own[k].shape)}"
        for k, v in state.items()
        if k in own and hasattr(v, "shape") and tuple(v.shape) != tuple(own[k].shape)
    ]
    return {
        "missing": sorted(k for k in own if k not in state),
        "unexpected": sorted(k for k in state if k not in own),
        "mismatched": sorted(mismatched),
    }


def format_keys(keys: Iterable[str], limit: int = KEYS_SHOWN) -> str:
    """``"a, b, c"``, or the first ``limit`` keys and ``"... (N in all)"`` for long lists."""
    keys = list(keys)
    shown = ", ".join(keys[:limit])
    return shown + (f", ... ({len(keys)} in all)" if len(keys) > limit else "")


def describe_key_report(report: Mapping[str, list[str]], limit: int = KEYS_SHOWN) -> str:
    """One line such as ``"2 missing [a, b]; 1 mismatched [c: checkpoint (3,) vs model (4,)]"``."""
    return "; ".join(
        f"{len(keys)} {kind} [{format_keys(keys, limit)}]" for kind, keys in report.items() if keys
    )


__all__ = ["KEYS_SHOWN", "compare_state_dict", "describe_key_report", "format_keys", "strip_wrapper_prefixes",
           "unwrap_model"]
