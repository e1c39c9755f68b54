"""A finite loss with a non-finite gradient: the step is skipped (on every rank), counted, logged
and saved, and a streak stops the run; with a grad scaler the scaler's own skip is not counted.

The NaN is injected by a tensor hook on one parameter, so the loss stays finite and only the
backward pass goes bad, as an overflow inside a layer would.
"""

import subprocess
import sys
import textwrap

import pytest
import torch
from torch import nn

import _runs
from ppmstereo.config import load_config
from ppmstereo.training import loop
from ppmstereo.checkpoint import load_checkpoint

CONFIG = str(_runs.REPO / "configs" / "train" / "synthetic.yaml")


def _poison(model: nn.Module, bad_calls: set[int], value: float = float("nan")) -> list[int]:
    """Multiply the first parameter's gradient by ``value`` on the given (1-based) backward calls."""
    param, calls = next(model.parameters()), [0]

    def hook(grad):
        calls[0] += 1
        return grad * value if calls[0] in bad_calls else grad

    param.register_hook(hook)
    return calls


def _run(monkeypatch, tmp_path, name, bad_calls, *overrides, value=float("nan")):
    real = loop.build_trainer

    def build(*args, **kwargs):
        tr = real(*args, **kwargs)
        _poison(tr.bare_model, bad_calls, value)
        return tr

    monkeypatch.setattr(loop, "build_trainer", build)
    cfg = load_config(CONFIG, [*_runs.TINY, "train.ddp_backend=auto", "train.save_every=1", "train.keep_last=5",
                               f"run.dir={tmp_path}", f"run.name={name}", *overrides])
    return loop.run_training(cfg)


def _same_weights(a: dict, b: dict) -> bool:
    return all(torch.equal(a["model"][k], b["model"][k]) for k in a["model"])


@pytest.mark.parametrize("clip", ["0", "1.0"])
@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_a_non_finite_gradient_skips_the_step(monkeypatch, tmp_path, clip, value):
    run_dir = _run(monkeypatch, tmp_path, "g", {2}, "train.steps=3", f"train.clip_grad={clip}", value=value)
    ckpt = run_dir / "checkpoints"
    first, second, last = (load_checkpoint(ckpt / f"step_00000{s}.pt") for s in (1, 2, 3))
    assert _same_weights(first, second), "the skipped step changed the weights"
    assert not _same_weights(second, last)
    assert last["nonfinite_total"] == 1 and last["nonfinite_grad_total"] == 1 and last["nonfinite_streak"] == 0
    assert {int(s["step"]) for s in last["optimizer"]["state"].values()} == {2}  # 3 steps, 2 updates
    log = (run_dir / "train.log").read_text()
    assert "step 2: non-finite gradient norm, update skipped (1 in a row, 1 in all)" in log
    assert "step 1/3" in log and "grad_norm=" in log


def test_a_streak_of_non_finite_gradients_stops_the_run(monkeypatch, tmp_path):
    with pytest.raises(loop.TrainingDiverged, match="after 2 non-finite steps in a row .*gradient norm"):
        _run(monkeypatch, tmp_path, "s", {2, 3, 4}, "train.steps=5", "train.max_nonfinite=2")
    saved = load_checkpoint(tmp_path / "s" / "checkpoints" / "last.pt")
    # step 3 raised before its save: the last checkpoint holds step 2 and its streak of one
    assert saved["step"] == 2 and saved["nonfinite_streak"] == 1


def test_the_grad_scalers_skip_is_its_own(tmp_path):
    """fp16 is CUDA-only here, so the scaler is given directly: an infinite gradient is the
    scaler's skip (its scale halves, the weights stay), not a non-finite step."""
    cfg = load_config(CONFIG, [*_runs.TINY, "train.ddp_backend=auto", f"run.dir={tmp_path}", "run.name=a"])
    from ppmstereo.training.distributed import init_distributed

    info = init_distributed(cfg.train.device, cfg.train.ddp_backend)
    (tmp_path / "a").mkdir()
    tr = loop.build_trainer(cfg, info, tmp_path / "a")
    tr.scaler = torch.amp.GradScaler("cpu", init_scale=2.0 ** 8)
    _poison(tr.bare_model, {1}, float("inf"))
    before = {k: v.clone() for k, v in tr.bare_model.state_dict().items()}
    batch = next(iter(tr.loader))
    _, skipped, _ = loop.train_step(tr, [batch])
    assert skipped == "amp" and tr.scaler.get_scale() == 2.0 ** 7
    assert all(torch.equal(before[k], v) for k, v in tr.bare_model.state_dict().items())
    state = loop.TrainState()
    loop._count_skipped(tr, state, skipped)
    assert state.amp_skipped_total == 1 and state.nonfinite_total == 0 and state.nonfinite_streak == 0
    _, skipped, _ = loop.train_step(tr, [batch])
    assert skipped is None and not all(torch.equal(before[k], v) for k, v in tr.bare_model.state_dict().items())


def test_clipping_with_the_computed_norm_is_clip_grad_norm():
    torch.manual_seed(0)
    a, b = nn.Linear(5, 3), nn.Linear(5, 3)
    b.load_state_dict(a.state_dict())
    x = torch.randn(4, 5)
    for m in (a, b):
        (m(x) ** 2).sum().backward()
    expected = nn.utils.clip_grad_norm_(a.parameters(), 0.1)
    norm = loop.gradient_norm(b)
    nn.utils.clip_grads_with_norm_(b.parameters(), 0.1, norm)
    assert torch.equal(norm, expected)
    assert all(torch.equal(p.grad, q.grad) for p, q in zip(a.parameters(), b.parameters()))


DRIVER = """
import runpy, sys
from ppmstereo.training import loop

real = loop.build_trainer

def build(*args, **kwargs):
    tr = real(*args, **kwargs)
    if tr.info.rank == 0:  # rank 1's gradient stays finite: the all-reduce carries the NaN
        param, calls = next(tr.bare_model.parameters()), [0]
        def hook(grad):
            calls[0] += 1
            return grad * float("nan") if calls[0] == 2 else grad
        param.register_hook(hook)
    return tr

loop.build_trainer = build
sys.argv = [{train!r}, *sys.argv[1:]]
runpy.run_path({train!r}, run_name="__main__")
"""


def test_two_gloo_ranks_skip_a_non_finite_gradient_together(tmp_path):
    driver = tmp_path / "driver.py"
    driver.write_text(textwrap.dedent(DRIVER.format(train=str(_runs.REPO / "train.py"))))
    args = [*_runs.TINY, "train.steps=3", "train.save_every=1", "train.keep_last=5", "train.clip_grad=0",
            f"run.dir={tmp_path}", "run.name=ddp"]
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           str(driver), *args]
    done = subprocess.run(cmd, env=_runs.env(), capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    ckpt = tmp_path / "ddp" / "checkpoints"
    first, second, last = (load_checkpoint(ckpt / f"step_00000{s}.pt") for s in (1, 2, 3))
    assert _same_weights(first, second) and not _same_weights(second, last)
    assert last["nonfinite_grad_total"] == 1 and last["world_size"] == 2
    log = (tmp_path / "ddp" / "train.log").read_text()
    assert "step 2: non-finite gradient norm, update skipped" in log
    assert "replicas identical on 2 ranks" in log  # both ranks skipped: no replica updated alone
