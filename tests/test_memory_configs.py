"""Every ablation config (configs/ablation/*.yaml) loads, changes only memory keys, builds its
memory, and runs one forward pass of the tiny model."""

from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf

from ppmstereo.config import load_config
from ppmstereo.memory import build_memory
from ppmstereo.networks import build_model

ROOT = Path(__file__).resolve().parents[1]
ABLATIONS = sorted((ROOT / "configs" / "ablation").glob("*.yaml"))
TINY = ROOT / "configs" / "model" / "ppmstereo_tiny.yaml"


def over_tiny(path: Path, tmp_path: Path):
    combo = tmp_path / f"tiny_{path.name}"
    combo.write_text(f"base: [{TINY}, {path.resolve()}]\n")
    return load_config(str(combo))


def test_there_is_one_file_per_table_row():
    names = {p.stem for p in ABLATIONS}
    for policy in ("none", "full", "memflow", "latest", "random", "xmem", "rmem", "ppm"):
        assert f"buffer_{policy}" in names
    assert {"k1", "k3", "k5", "k7", "pick_off", "play_off", "weights_off", "pe_off"} <= names


@pytest.mark.parametrize("path", ABLATIONS, ids=lambda p: p.stem)
def test_ablation_is_a_small_memory_delta(path):
    cfg = load_config(str(path))  # loads alone over the schema defaults
    delta = OmegaConf.load(path)
    assert set(delta.keys()) == {"model"} and set(delta.model.keys()) == {"memory"}
    given = {k: v for k, v in delta.model.memory.items() if k != "options"}
    given.update({f"options.{p}.{k}": v for p, opts in delta.model.memory.get("options", {}).items()
                  for k, v in opts.items()})
    assert 1 <= len(given) <= 3
    for key, value in given.items():
        assert OmegaConf.select(cfg.model.memory, key) == value
    mem = build_memory(cfg.model.memory, context_dim=8, value_dim=8)
    assert mem.out_channels == 8


@pytest.mark.parametrize("path", ABLATIONS, ids=lambda p: p.stem)
def test_ablation_over_tiny_model_runs_one_forward(path, tmp_path):
    cfg = over_tiny(path, tmp_path)
    torch.manual_seed(0)
    model = build_model(cfg.model).eval()
    left = torch.rand(1, 3, 3, 64, 96) * 255
    right = torch.roll(left, shifts=-2, dims=-1)
    with torch.no_grad():
        out = model(left, right)
    assert out.disparity.shape == (1, 3, 1, 64, 96)
    assert torch.isfinite(out.disparity).all()
