"""Sequence + confidence loss against hand-computed values (paper and released-code variants)."""

import math
from pathlib import Path

import pytest
import torch

from ppmstereo.config import load_config
from ppmstereo.losses import SequenceLoss, build_loss, valid_mask


def _t(values):
    """(1, T=2, 1, 1, 2) tensor from a 2x2 nested list [frame][pixel]."""
    return torch.tensor(values, dtype=torch.float32).view(1, 2, 1, 1, 2)


GT = _t([[10.0, 20.0], [5.0, 600.0]])  # the 600 px pixel is invalid (>= 512)
VALID = torch.ones(1, 2, 1, 1, 2, dtype=torch.bool)
P1 = _t([[12.0, 19.0], [5.0, 0.0]])  # errors 2, 1, 0 (and an invalid pixel)
P2 = _t([[10.5, 24.0], [4.0, 0.0]])  # errors 0.5, 4, 1
U1 = _t([[0.5, 0.5], [0.5, 0.5]])
U2 = _t([[1.0, 0.0], [0.2, 0.9]])


def test_paper_loss_hand_computed():
    loss_fn = SequenceLoss(gamma=0.9, gamma_mode="paper", conf_target="paper", conf_sigma=5.0)
    loss, m = loss_fn([P1, P2], [U1, U2], GT, VALID)
    e1, e2 = [2.0, 1.0, 0.0], [0.5, 4.0, 1.0]
    l_d = 0.9 * sum(e1) / 3 + 1.0 * sum(e2) / 3
    c1 = sum(abs(0.5 - math.exp(-e / 5)) for e in e1) / 3
    c2 = sum(abs(u - math.exp(-e / 5)) for u, e in zip([1.0, 0.0, 0.2], e2)) / 3
    l_c = 0.9 * c1 + c2
    assert m["loss_disp"] == pytest.approx(l_d, rel=1e-5)
    assert m["loss_conf"] == pytest.approx(l_c, rel=1e-5)
    assert float(loss) == pytest.approx(l_d + l_c, rel=1e-5) and m["loss"] == pytest.approx(l_d + l_c, rel=1e-5)
    assert m["epe"] == pytest.approx(5.5 / 3, rel=1e-5)
    assert m["bad_1px"] == pytest.approx(100 / 3, rel=1e-5)  # only the 4 px error is > 1
    assert m["bad_3px"] == pytest.approx(100 / 3, rel=1e-5)
    # The metrics stay 0-dim tensors without a graph: the logger reads them once per logging step.
    assert all(isinstance(v, torch.Tensor) and v.dim() == 0 and not v.requires_grad for v in m.values())


def test_official_loss_hand_computed():
    loss_fn = SequenceLoss(gamma=0.9, gamma_mode="official", conf_target="official")
    p0 = _t([[13.0, 20.0], [5.0, 0.0]])  # errors 3, 0, 0
    u0 = _t([[0.3, 0.9], [1.0, 0.0]])
    loss, m = loss_fn([p0, P1, P2], [u0, U1, U2], GT, VALID)
    g = 0.9 ** (15 / 2)  # gamma' = 0.9^(15/(N-1)), N = 3
    w = [g**2, g, 1.0]
    errs = [[3.0, 0.0, 0.0], [2.0, 1.0, 0.0], [0.5, 4.0, 1.0]]
    us = [[0.3, 0.9, 1.0], [0.5, 0.5, 0.5], [1.0, 0.0, 0.2]]
    target = lambda e: math.exp(-0.9 * e / 7) + 0.01  # noqa: E731
    l_d = sum(wi * sum(e) / 3 for wi, e in zip(w, errs))
    l_c = sum(wi * sum(abs(u - target(e)) for u, e in zip(uu, ee)) / 3 for wi, uu, ee in zip(w, us, errs))
    assert m["loss_disp"] == pytest.approx(l_d, rel=1e-5)
    assert m["loss_conf"] == pytest.approx(l_c, rel=1e-5)
    assert float(loss) == pytest.approx(l_d + l_c, rel=1e-5)
    assert SequenceLoss(gamma_mode="official").weights(1) == [1.0]
    assert SequenceLoss(gamma_mode="official").weights(20)[0] == pytest.approx(0.9**15)


@pytest.mark.parametrize("mode,flows", [("paper", False), ("official", True)])
def test_confidence_target_gradient(mode, flows):
    """The paper detaches the target; the release lets the gradient reach the disparity."""
    loss_fn = SequenceLoss(conf_target=mode, conf_weight=1.0)
    pred = P2.clone().requires_grad_(True)
    loss_fn([pred], [U2], GT, VALID)[0].backward()
    disp_only = SequenceLoss(conf_weight=0.0)
    pred2 = P2.clone().requires_grad_(True)
    disp_only([pred2], [U2], GT, VALID)[0].backward()
    assert torch.allclose(pred.grad, pred2.grad) != flows


def test_invalid_pixels_and_empty_mask():
    gt = _t([[float("nan"), -1.0], [0.0, float("inf")]])
    mask = valid_mask(gt, VALID, 512.0)
    assert not mask.any()
    pred = P1.clone().requires_grad_(True)
    loss, m = SequenceLoss()([pred], [U1], gt, VALID)
    loss.backward()
    assert float(loss.detach()) == 0.0 and torch.isfinite(pred.grad).all() and m["epe"] == 0.0
    given = VALID.clone()
    given[0, 0, 0, 0, 0] = False  # the given mask is respected
    _, m = SequenceLoss()([P2], [], GT, given)
    assert m["epe"] == pytest.approx(5.0 / 2) and m["loss_conf"] == 0.0


def test_build_loss_and_errors():
    loss_fn = build_loss(load_config(str(Path(__file__).resolve().parents[1] / "configs/model/ppmstereo_official.yaml")).loss)
    assert loss_fn.gamma_mode == "official" and loss_fn.conf_target == "official"
    with pytest.raises(ValueError, match="gamma_mode"):
        SequenceLoss(gamma_mode="raft")
    with pytest.raises(ValueError, match="confidences"):
        SequenceLoss()([P1, P2], [U1], GT, VALID)
    with pytest.raises(ValueError, match="does not match"):
        SequenceLoss()([P1[..., :1]], [], GT, VALID)


def test_the_confidence_term_can_take_its_own_decay():
    """The paper presets: the normalised decay on L_d, the paper's gamma^(N-n) on L_conf."""
    mixed = SequenceLoss(gamma=0.9, gamma_mode="official", conf_gamma_mode="paper", conf_target="paper")
    _, m = mixed([P1, P2], [U1, U2], GT, VALID)
    g = 0.9 ** 15  # gamma' = 0.9^(15/(N-1)), N = 2
    e1, e2 = [2.0, 1.0, 0.0], [0.5, 4.0, 1.0]
    c1 = sum(abs(0.5 - math.exp(-e / 5)) for e in e1) / 3
    c2 = sum(abs(u - math.exp(-e / 5)) for u, e in zip([1.0, 0.0, 0.2], e2)) / 3
    assert m["loss_disp"] == pytest.approx(g * sum(e1) / 3 + sum(e2) / 3, rel=1e-5)
    assert m["loss_conf"] == pytest.approx(0.9 * c1 + c2, rel=1e-5)
    same = SequenceLoss(gamma=0.9, gamma_mode="official", conf_target="paper")([P1, P2], [U1, U2], GT, VALID)[1]
    assert same["loss_conf"] == pytest.approx(g * c1 + c2, rel=1e-5)
    with pytest.raises(ValueError, match="conf_gamma_mode"):
        SequenceLoss(conf_gamma_mode="linear")
    recipe = load_config(str(Path(__file__).resolve().parents[1] / "configs/train/sceneflow.yaml"))
    assert (recipe.loss.gamma_mode, recipe.loss.conf_gamma_mode) == ("official", "paper")
    assert build_loss(recipe.loss).conf_gamma_mode == "paper"
