"""Checkpoints: atomic save, clear errors, strict loading, RNG round trip, fine-tuning init."""

import random

import numpy as np
import pytest
import torch
from torch import nn

import ppmstereo.checkpoint as ckpt
import ppmstereo.model_loading
import ppmstereo.training.checkpoint as training_ckpt
from ppmstereo.checkpoint import (
    CheckpointError, load_checkpoint, load_pretrained, load_state_dict_strict, save_checkpoint, save_model_checkpoint,
)
from ppmstereo.state_dict import format_keys, unwrap_model
from ppmstereo.errors import UserError
from ppmstereo.model_loading import build_model_from_checkpoint
from ppmstereo.config import load_config
from ppmstereo.training.checkpoint import capture_rng_state, restore_rng_state


class _Small(nn.Module):
    """A stand-in model: two layers, so key mismatches can be made by dropping one."""

    def __init__(self, extra: bool = False) -> None:
        super().__init__()
        self.a = nn.Linear(3, 4)
        self.b = nn.Linear(4, 2)
        if extra:
            self.head = nn.Linear(2, 1)


def test_save_load_round_trip_is_atomic(tmp_path):
    model = _Small()
    path = save_checkpoint(tmp_path / "ck" / "last.pt", {"model": model.state_dict(), "step": 3})
    assert path.is_file()
    assert [p.name for p in path.parent.iterdir()] == ["last.pt"]  # no temp file left behind
    payload = load_checkpoint(path)
    assert payload["step"] == 3 and payload["format"] == "ppmstereo-checkpoint"
    assert torch.equal(payload["model"]["a.weight"], model.a.weight)


def test_missing_truncated_corrupt_foreign(tmp_path):
    with pytest.raises(CheckpointError, match="not found.*nope.pt"):
        load_checkpoint(tmp_path / "nope.pt")
    good = save_checkpoint(tmp_path / "good.pt", {"model": _Small().state_dict()})
    data = good.read_bytes()
    (tmp_path / "trunc.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="trunc.pt.*truncated or corrupt"):
        load_checkpoint(tmp_path / "trunc.pt")
    (tmp_path / "junk.pt").write_bytes(b"definitely not a checkpoint" * 10)
    with pytest.raises(CheckpointError, match="junk.pt"):
        load_checkpoint(tmp_path / "junk.pt")
    (tmp_path / "empty.pt").write_bytes(b"")
    with pytest.raises(CheckpointError, match="empty"):
        load_checkpoint(tmp_path / "empty.pt")
    torch.save({"weights": torch.zeros(1)}, tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError, match="not a ppmstereo checkpoint"):
        load_checkpoint(tmp_path / "foreign.pt")
    assert issubclass(CheckpointError, UserError)


def test_rng_round_trip():
    random.seed(1), np.random.seed(2), torch.manual_seed(3)
    state = capture_rng_state()
    first = (random.random(), np.random.rand(), torch.rand(2))
    restore_rng_state(state)
    second = (random.random(), np.random.rand(), torch.rand(2))
    assert first[0] == second[0] and first[1] == second[1] and torch.equal(first[2], second[2])


def test_rng_state_survives_weights_only_load(tmp_path):
    state = capture_rng_state()
    path = save_checkpoint(tmp_path / "rng.pt", {"rng": state})
    expected = torch.rand(3)
    restore_rng_state(load_checkpoint(path)["rng"])
    assert torch.equal(torch.rand(3), expected)


def test_load_pretrained_missing_and_unexpected(tmp_path):
    src = _Small()
    path = save_checkpoint(tmp_path / "src.pt", {"model": src.state_dict()})
    target = _Small(extra=True)
    with pytest.raises(CheckpointError, match=r"missing \[head.bias, head.weight\]"):
        load_pretrained(target, path)
    report = load_pretrained(target, path, allow_missing=True)
    assert report["missing"] == ["head.bias", "head.weight"]
    assert torch.equal(target.a.weight, src.a.weight)
    # the other direction: file has keys the model lacks
    big = save_checkpoint(tmp_path / "big.pt", {"model": _Small(extra=True).state_dict()})
    with pytest.raises(CheckpointError, match="unexpected"):
        load_pretrained(_Small(), big)
    assert load_pretrained(_Small(), big, allow_unexpected=True)["unexpected"] == [
        "head.bias",
        "head.weight",
    ]


def test_load_pretrained_plain_state_dict_and_shape_mismatch(tmp_path):
    src = _Small()
    # a DDP-style plain state dict loads into the bare model
    torch.save({f"module.{k}": v for k, v in src.state_dict().items()}, tmp_path / "plain.pt")
    dst = _Small()
    load_pretrained(dst, tmp_path / "plain.pt")
    assert torch.equal(dst.b.weight, src.b.weight)
    bad = {k: v for k, v in src.state_dict().items()}
    bad["a.weight"] = torch.zeros(5, 3)
    torch.save(bad, tmp_path / "bad.pt")
    with pytest.raises(CheckpointError, match="mismatched"):
        load_pretrained(_Small(), tmp_path / "bad.pt", allow_missing=True, allow_unexpected=True)
    with pytest.raises(CheckpointError, match="init_weights checkpoint not found"):
        load_pretrained(_Small(), tmp_path / "missing.pt")


def test_unwrap_model():
    inner = _Small()
    wrapper = nn.Module()
    wrapper.module = inner
    assert unwrap_model(wrapper) is inner


# ---- the shared module: old import path, strict loading, self-describing weights ---------------


def test_the_old_import_paths_are_gone():
    """The back-compat re-exports were dropped (docs/changelog.md): one place per name."""
    for name in ("load_checkpoint", "load_pretrained", "CheckpointError", "stored_config", "unwrap_model"):
        assert not hasattr(training_ckpt, name), name
    assert not hasattr(ckpt, "build_model_from_checkpoint")
    with pytest.raises(AttributeError):
        ckpt.no_such_name
    assert build_model_from_checkpoint.__module__ == "ppmstereo.model_loading"


def _one_line(exc_info) -> str:
    message = str(exc_info.value)
    assert "\n" not in message
    return message


def test_strict_load_errors_count_and_list_keys():
    with pytest.raises(CheckpointError) as exc:
        load_state_dict_strict(_Small(extra=True), _Small().state_dict(), "weights w.pt")
    assert (
        _one_line(exc) == "weights w.pt does not fit the model: 2 missing [head.bias, head.weight]"
    )
    bad = _Small(extra=True).state_dict()
    bad["a.weight"] = torch.zeros(4, 5)
    with pytest.raises(CheckpointError) as exc:
        load_state_dict_strict(_Small(), bad, "weights w.pt")
    assert (
        "2 unexpected [head.bias, head.weight]; 1 mismatched [a.weight: checkpoint (4, 5) vs model (4, 3)]"
        in _one_line(exc)
    )
    model = _Small()
    wrapper = nn.Module()
    wrapper.module = model
    src = _Small().state_dict()
    load_state_dict_strict(wrapper, src, "weights")  # loads into the unwrapped model
    assert torch.equal(model.a.weight, src["a.weight"])


def test_long_key_lists_are_truncated_with_a_count():
    keys = [f"k{i}" for i in range(9)]
    assert format_keys(keys) == "k0, k1, k2, k3, k4, ... (9 in all)"
    assert format_keys(keys[:3]) == "k0, k1, k2"


def _tiny_cfg():
    from pathlib import Path

    return load_config(
        str(Path(__file__).resolve().parents[1] / "configs/model/ppmstereo_tiny.yaml")
    )


def test_model_checkpoint_round_trip_and_strict_rebuild(tmp_path, monkeypatch):
    """save_model_checkpoint -> build_model_from_checkpoint, with a stand-in builder."""
    monkeypatch.setattr(ppmstereo.model_loading, "build_model", lambda model_cfg: _Small())
    cfg = _tiny_cfg()
    src = _Small()
    path = save_model_checkpoint(
        tmp_path / "w.pt", src.state_dict(), cfg, converted_from={"arch": "toy"}
    )
    payload = load_checkpoint(path)
    assert (
        payload["converted_from"] == {"arch": "toy"}
        and payload["config"]["model"]["hidden_dim"] == cfg.model.hidden_dim
    )
    model, stored = build_model_from_checkpoint(path)
    assert not model.training and torch.equal(model.b.weight, src.b.weight)
    assert stored.model == cfg.model
    partial = {k: v for k, v in src.state_dict().items() if k != "b.bias"}
    save_model_checkpoint(tmp_path / "partial.pt", partial, cfg)
    with pytest.raises(CheckpointError) as exc:
        build_model_from_checkpoint(tmp_path / "partial.pt")
    assert "partial.pt" in _one_line(exc) and "1 missing [b.bias]" in _one_line(exc)
    with pytest.raises(ValueError, match="reserved"):
        save_model_checkpoint(tmp_path / "x.pt", partial, cfg, model={})


def test_init_weights_from_a_converted_checkpoint_is_strict(tmp_path):
    cfg = _tiny_cfg()
    path = save_model_checkpoint(
        tmp_path / "conv.pt", _Small().state_dict(), cfg, converted_from={"arch": "dynamicstereo"}
    )
    assert load_pretrained(_Small(), path) == {"missing": [], "unexpected": [], "mismatched": []}
    with pytest.raises(CheckpointError) as exc:
        load_pretrained(_Small(extra=True), path)
    message = _one_line(exc)
    assert "2 missing [head.bias, head.weight]" in message
    assert (
        "its weights are the dynamicstereo preset's: train with configs/model/dynamicstereo.yaml"
        in message
    )


def test_labels_name_the_network_and_where_its_weights_come_from(tmp_path):
    from pathlib import Path

    from ppmstereo.model_loading import checkpoint_label, network_name

    configs = Path(__file__).resolve().parents[1] / "configs" / "model"
    ds = load_config(str(configs / "dynamicstereo.yaml"))
    assert network_name(ds.model) == "DynamicStereo"
    assert network_name(_tiny_cfg().model) == network_name(load_config(str(configs / "ppmstereo.yaml")).model) == "PPMStereo"
    sd = _Small().state_dict()
    assert checkpoint_label(save_model_checkpoint(tmp_path / "a.pt", sd, ds, converted_from={"arch": "dynamicstereo"})) \
        == "DynamicStereo (released weights)"
    assert checkpoint_label(save_model_checkpoint(tmp_path / "s.pt", sd, ds, converted_from={
        "arch": "dynamicstereo", "setting": "DR + SF"})) == "DynamicStereo (released weights, DR + SF)"
    assert checkpoint_label(save_model_checkpoint(tmp_path / "b.pt", sd, ds)) == "DynamicStereo (ours)"
    assert checkpoint_label(save_model_checkpoint(tmp_path / "c.pt", sd, _tiny_cfg())) == "PPMStereo (ours)"
