"""train.activation_checkpointing: each refinement iteration recomputed in backward gives the same
loss and gradients, keeps fewer tensors for backward, and records the memory's trace and
diagnostics once."""

from pathlib import Path

import torch

from ppmstereo.config import load_config
from ppmstereo.losses import build_loss
from ppmstereo.networks import build_model

CONFIG = str(Path(__file__).resolve().parents[1] / "configs" / "train" / "synthetic.yaml")


def _step(checkpointing: bool, policy: str = "ppm"):
    cfg = load_config(CONFIG, [f"model.memory.policy={policy}", "model.train_iters=3", "model.memory.alpha_init=0.1"])
    torch.manual_seed(0)
    model = build_model(cfg.model).train()
    model.activation_checkpointing = checkpointing
    g = torch.Generator().manual_seed(1)
    left = torch.rand(1, 3, 3, 64, 128, generator=g) * 255
    right = left.roll(-3, dims=-1)
    gt = torch.full((1, 3, 1, 64, 128), 3.0)
    states = model.init_memory_states(1, 3, left.device, trace=True, stats=True)
    saved = []
    with torch.autograd.graph.saved_tensors_hooks(lambda t: saved.append(t.numel()) or t, lambda t: t):
        out = model(left, right, memory_states=states)
    loss, _ = build_loss(cfg.loss)(out.predictions, out.confidences, gt, torch.ones_like(gt, dtype=torch.bool))
    loss.backward()
    grads = {n: p.grad.clone() for n, p in model.named_parameters() if p.requires_grad and p.grad is not None}
    trainable = [n for n, p in model.named_parameters() if p.requires_grad]
    return loss.detach(), grads, trainable, sum(saved), out


def test_same_loss_and_gradients_with_fewer_saved_tensors():
    loss, grads, trainable, saved, out = _step(False)
    loss_c, grads_c, _, saved_c, out_c = _step(True)
    assert torch.equal(loss, loss_c)
    assert set(grads) == set(grads_c) == set(trainable), "every parameter gets a gradient"
    for name, g in grads.items():
        assert torch.allclose(g, grads_c[name], rtol=1e-5, atol=1e-7), name
        assert torch.isfinite(grads_c[name]).all(), name
    # what the forward keeps for backward outside the recomputed iterations (43 M -> 19 M values here)
    assert saved_c < saved / 2, (saved_c, saved)
    # the trace and the diagnostics: one record per read-out, as without checkpointing
    for s, s_c in zip(out.memory_states, out_c.memory_states):
        assert len(s_c.trace) == len(s.trace) == s.iteration == s_c.iteration
        assert len(s_c.stats) == len(s.stats)


def test_off_in_eval_and_without_grad():
    cfg = load_config(CONFIG, ["model.train_iters=2"])
    torch.manual_seed(0)
    model = build_model(cfg.model).eval()
    left = torch.rand(1, 2, 3, 64, 128) * 255
    plain = model(left, left.roll(-2, dims=-1), iters=2).disparity
    model.activation_checkpointing = True
    with torch.no_grad():
        assert torch.equal(model(left, left.roll(-2, dims=-1), iters=2).disparity, plain)
