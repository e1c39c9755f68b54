"""The moving average of the weights (train.ema_decay): its arithmetic, and a run that keeps it.

The arithmetic against the closed form; what it covers (trainable parameters and float buffers,
not frozen parameters); the swap restores the raw weights bit for bit; a tiny ``train.py`` run
with it on has the same raw weights as one without, stores the average, refuses a resume with
another decay, and evaluation loads it (``eval.use_ema=false``: the raw weights). Its bit-exact
resume after SIGTERM and SIGKILL is checked in tests/test_train_resume.py.
"""

import subprocess
import sys
from pathlib import Path

import pytest
import torch
from torch import nn

from ppmstereo.checkpoint import load_checkpoint
from ppmstereo.model_loading import build_model_from_checkpoint, checkpoint_label
from ppmstereo.weight_average import PAYLOAD_KEY, WeightAverage, averaged_names, model_state

REPO = Path(__file__).resolve().parents[1]


class _Net(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.lin = nn.Linear(2, 1)
        self.norm = nn.BatchNorm1d(1)  # running_mean/var (float) and num_batches_tracked (int)
        self.frozen = nn.Linear(1, 1).requires_grad_(False)


def test_the_average_is_the_closed_form():
    """avg_n = d^n w_0 + (1 - d) sum_k d^(n-k) w_k for weights w_1..w_n after each update."""
    net, d = _Net(), 0.75
    w = [torch.full_like(net.lin.weight, float(v)) for v in (2.0, -1.0, 4.0, 0.5)]
    with torch.no_grad():
        net.lin.weight.copy_(w[0])
    avg = WeightAverage(net, d)
    for k in range(1, 4):
        with torch.no_grad():
            net.lin.weight.copy_(w[k])
        avg.update(net)
    want = d ** 3 * w[0] + (1 - d) * (d ** 2 * w[1] + d * w[2] + w[3])
    torch.testing.assert_close(avg.weights["lin.weight"], want, rtol=0, atol=1e-6)
    assert avg.updates == 3


def test_it_covers_trainable_parameters_and_float_buffers():
    net = _Net()
    assert averaged_names(net) == ["lin.weight", "lin.bias", "norm.weight", "norm.bias",
                                   "norm.running_mean", "norm.running_var"]
    with pytest.raises(ValueError, match=r"train.ema_decay must be in \(0, 1\)"):
        WeightAverage(net, 1.0)


def test_swapped_in_holds_the_average_then_the_raw_weights_bit_for_bit():
    net = _Net()
    avg = WeightAverage(net, 0.5)
    raw = {k: v.clone() for k, v in net.state_dict().items()}
    with torch.no_grad():
        for p in net.parameters():
            p.add_(torch.randn_like(p))
    avg.update(net)
    moved = {k: v.clone() for k, v in net.state_dict().items()}
    with pytest.raises(RuntimeError, match="inside"):
        with avg.swapped_in(net):
            torch.testing.assert_close(net.lin.weight, 0.5 * (raw["lin.weight"] + moved["lin.weight"]))
            assert torch.equal(net.frozen.weight, moved["frozen.weight"])  # not averaged
            raise RuntimeError("inside")
    assert all(torch.equal(v, moved[k]) for k, v in net.state_dict().items())


def test_a_saved_average_must_fit_the_model():
    net = _Net()
    state = WeightAverage(net, 0.9).state_dict()
    other = WeightAverage(nn.Linear(2, 1), 0.9)
    with pytest.raises(ValueError, match=r"missing \['lin.weight'.*unexpected \['lin.weight'|weight average"):
        other.load_state_dict(state)
    payload = {"model": {"a": torch.zeros(1)}, PAYLOAD_KEY: {"decay": 0.9, "updates": 1, "weights": {"b": torch.ones(1)}}}
    with pytest.raises(ValueError, match=r"names weights its model lacks: \['b'\]"):
        model_state(payload)
    assert model_state(payload, use_average=False)["a"].item() == 0.0


ARGS = [
    "data.synthetic.height=32", "data.synthetic.width=64", "data.synthetic.num_frames=3",
    "data.synthetic.num_train=5", "model.train_iters=2", "train.batch_size=1",
    "train.save_every=2", "train.keep_last=1", "train.val_every=-1", "train.log_every=1",
    "train.image_every=0", "train.device=cpu",
]
ENV = {"OMP_NUM_THREADS": "2", "MKL_NUM_THREADS": "2"}


def _train(run_dir: Path, name: str, *extra: str) -> dict:
    import os
    done = subprocess.run([sys.executable, str(REPO / "train.py"), *ARGS, f"run.dir={run_dir}",
                           f"run.name={name}", *extra], env={**os.environ, **ENV},
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    return load_checkpoint(run_dir / name / "checkpoints" / "last.pt")


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict:
    root = tmp_path_factory.mktemp("ema")
    out = {"plain": _train(root, "plain", "train.steps=4"),
           "ema": _train(root, "ema", "train.steps=4", "train.ema_decay=0.5")}
    out["root"] = root
    return out


def test_the_average_leaves_the_training_as_it_was(runs):
    plain, ema = runs["plain"], runs["ema"]
    assert plain[PAYLOAD_KEY] is None
    assert all(torch.equal(plain["model"][k], ema["model"][k]) for k in plain["model"])
    average = ema[PAYLOAD_KEY]
    assert average["decay"] == 0.5 and average["updates"] == 4
    name = "update_blocks.0.gru.convz.weight" if "update_blocks.0.gru.convz.weight" in average["weights"] \
        else next(iter(average["weights"]))
    assert not torch.equal(average["weights"][name], ema["model"][name])  # an average, not the last weights


def test_a_resume_may_not_change_the_decay(runs):
    import os
    done = subprocess.run([sys.executable, str(REPO / "train.py"), *ARGS, f"run.dir={runs['root']}",
                           "run.name=ema", "train.steps=6", "train.ema_decay=0.9"], env={**os.environ, **ENV},
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 2 and "train.ema_decay: 0.5 -> 0.9" in done.stderr, done.stderr[-2000:]


def test_evaluation_loads_the_average_unless_told_not_to(runs):
    path = runs["root"] / "ema" / "checkpoints" / "last.pt"
    averaged, _ = build_model_from_checkpoint(path)
    raw, _ = build_model_from_checkpoint(path, use_average=False)
    average = runs["ema"][PAYLOAD_KEY]["weights"]
    for name, value in averaged.state_dict().items():
        want = average.get(name, runs["ema"]["model"][name])
        assert torch.equal(value, want), name
    assert all(torch.equal(v, runs["ema"]["model"][k]) for k, v in raw.state_dict().items())
    assert checkpoint_label(path) == "PPMStereo (ours, weight average)"
    assert checkpoint_label(path, use_average=False) == "PPMStereo (ours)"


def test_validation_during_training_scores_the_average(monkeypatch):
    """validate_and_record runs the validation with the average swapped in, then puts the raw
    weights back."""
    import ppmstereo.training.loop as loop
    from types import SimpleNamespace

    from ppmstereo.training.checkpoint import TrainState

    net = _Net()
    avg = WeightAverage(net, 0.5)
    with torch.no_grad():
        net.lin.weight.add_(1.0)
    raw = net.lin.weight.detach().clone()
    seen = []
    monkeypatch.setattr(loop, "run_validation", lambda tr, step, should_stop: seen.append(
        tr.bare_model.lin.weight.detach().clone()) or True)
    state = TrainState(step=5)
    loop.validate_and_record(SimpleNamespace(average=avg, bare_model=net), state)
    assert torch.equal(seen[0], avg.weights["lin.weight"]) and not torch.equal(seen[0], raw)
    assert torch.equal(net.lin.weight, raw) and state.validated_step == 5


def test_evaluate_reads_eval_use_ema(runs):
    from ppmstereo.config import load_config
    from ppmstereo.evaluation.model_predictor import load_evaluated_model

    path = runs["root"] / "ema" / "checkpoints" / "last.pt"
    name = next(iter(runs["ema"][PAYLOAD_KEY]["weights"]))
    for flag, want in (("true", runs["ema"][PAYLOAD_KEY]["weights"][name]), ("false", runs["ema"]["model"][name])):
        cfg = load_config(str(REPO / "configs" / "eval" / "synthetic.yaml"), [f"eval.use_ema={flag}"])
        model, _ = load_evaluated_model(cfg, torch.device("cpu"), path)
        assert torch.equal(model.state_dict()[name], want), flag
