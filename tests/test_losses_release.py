"""The release recipe's loss equals the released ``sequence_loss(...) / T``: value and gradients.

``tests/data/release_loss.npz`` was made by running the PPMStereo release's own loss
(``train_utils/losses.py``) in a scratch script, as its ``forward_batch`` calls it: stacked
predictions and confidences ``(N, B, T, 1, H, W)``, GT and valid ``(B, T, 1, H, W)``, divided by
T. The GT has one pixel whose disparities over the clip (450, 450, 300) pass the per-frame cap
of 512 but not the release's temporal one, sqrt(sum_t d_t^2) < 700, and one (400, 100, 300)
that passes both.
"""

from pathlib import Path

import numpy as np
import pytest
import torch

from ppmstereo.config import load_config
from ppmstereo.losses import SequenceLoss, build_loss, valid_mask

DATA = Path(__file__).parent / "data" / "release_loss.npz"
RELEASE = str(Path(__file__).resolve().parents[1] / "configs" / "train" / "ppmstereo_release.yaml")


def _release_loss() -> SequenceLoss:
    return build_loss(load_config(RELEASE, []).loss)


def test_release_recipe_loss_matches_the_released_numbers():
    ref = np.load(DATA)
    preds = torch.from_numpy(ref["predictions"]).requires_grad_(True)
    confs = torch.from_numpy(ref["confidences"]).requires_grad_(True)
    gt, valid = torch.from_numpy(ref["disparity"]), torch.from_numpy(ref["valid"])
    loss, _ = _release_loss()(list(preds), list(confs), gt, valid)
    loss.backward()
    assert loss.item() == pytest.approx(float(ref["loss"]), rel=1e-6)
    np.testing.assert_allclose(preds.grad.numpy(), ref["grad_predictions"], rtol=1e-5, atol=1e-10)
    np.testing.assert_allclose(confs.grad.numpy(), ref["grad_confidences"], rtol=1e-5, atol=1e-10)


def test_default_loss_differs_from_the_release():
    """The paper preset's loss is not the release's: the comparison above could fail."""
    ref = np.load(DATA)
    preds, confs = torch.from_numpy(ref["predictions"]), torch.from_numpy(ref["confidences"])
    gt, valid = torch.from_numpy(ref["disparity"]), torch.from_numpy(ref["valid"])
    loss, _ = SequenceLoss()(list(preds), list(confs), gt, valid)
    assert abs(loss.item() - float(ref["loss"])) > 1e-2


def test_temporal_norm_drops_a_pixel_in_every_frame():
    gt = torch.full((1, 3, 1, 2, 2), 10.0)
    gt[0, :, 0, 0, 0] = torch.tensor([450.0, 450.0, 300.0])
    ones = torch.ones_like(gt)
    plain = valid_mask(gt, ones, 512.0)
    capped = valid_mask(gt, ones, 512.0, max_temporal_norm=700.0)
    assert plain.all()
    assert not capped[0, :, 0, 0, 0].any() and capped.sum() == gt.numel() - 3
    assert not valid_mask(gt, ones * 0.4, 512.0).any()  # valid below 0.5 is invalid, as released


def test_per_frame_pooling_divides_by_t():
    torch.manual_seed(0)
    gt = torch.rand(1, 4, 1, 4, 4) * 10 + 1
    pred = [gt + torch.randn_like(gt)]
    mean, _ = SequenceLoss()(pred, [], gt, torch.ones_like(gt))
    per_frame, metrics = SequenceLoss(pooling="per_frame")(pred, [], gt, torch.ones_like(gt))
    assert per_frame.item() == pytest.approx(mean.item() / 4)
    assert float(metrics["loss"]) == pytest.approx(per_frame.item())
    with pytest.raises(ValueError, match="loss.pooling"):
        SequenceLoss(pooling="sum")
