"""The sign of α's gradient, counted at every applied training step and kept in the checkpoint."""

import math

import torch
from torch import nn

from ppmstereo.config import load_config
from ppmstereo.training import run_training
from ppmstereo.training.alpha_signs import alpha_parameters, count_alpha_signs, sign_consistency
from ppmstereo.checkpoint import load_checkpoint


class _Memory(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.alpha = nn.Parameter(torch.zeros(1))


class _Model(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.memories = nn.ModuleList([_Memory(), nn.Identity(), _Memory()])  # the middle one: no α


def test_counts_by_hand():
    model, counts = _Model(), {}
    assert list(alpha_parameters(model)) == ["1/16", "1/4"]
    for sign in (1.0, 1.0, -1.0, 1.0):
        model.memories[0].alpha.grad = torch.tensor([sign])
        model.memories[2].alpha.grad = None  # not reached by the loss: counted as zero
        count_alpha_signs(model, counts)
    assert counts == {"1/16": [3, 1, 0], "1/4": [0, 0, 4]}
    stats = sign_consistency(counts)
    assert stats["1/16"] == {"steps": 4.0, "positive": 0.75, "consistency": 0.5}
    assert stats["1/4"]["consistency"] == 0.0 and sign_consistency({}) == {}


def _config(tmp_path, steps: int):
    return load_config("configs/train/synthetic.yaml", [
        f"run.dir={tmp_path}", "run.name=signs", "data.synthetic.height=32", "data.synthetic.width=64",
        "data.synthetic.num_frames=3", "data.synthetic.num_train=4", "model.train_iters=2", f"train.steps={steps}",
        "train.val_every=-1", "train.image_every=0", "train.save_every=2", "train.device=cpu",
    ])


def test_training_run_stores_one_sign_per_step_and_scale(tmp_path):
    steps = 3
    run_dir = run_training(_config(tmp_path, steps))
    counts = load_checkpoint(run_dir / "checkpoints" / "last.pt")["alpha_grad_signs"]
    assert sorted(counts) == ["1/16", "1/4", "1/8"]
    assert all(sum(row) == steps for row in counts.values())
    assert any(row[2] < steps for row in counts.values())  # the loss reaches α: not all zero
    for row in sign_consistency(counts).values():
        assert 0.0 <= row["consistency"] <= 1.0 and math.isfinite(row["positive"])
    run_training(_config(tmp_path, 4))  # resumes at step 3 with the counts of the first run
    resumed = load_checkpoint(run_dir / "checkpoints" / "last.pt")["alpha_grad_signs"]
    assert all(sum(row) == 4 for row in resumed.values())
