"""Loss edge cases the hand-computed loss tests do not pin: the GT validity range at its ends
and the training log's bad-pixel rates at their thresholds."""

import pytest
import torch

from ppmstereo.losses import SequenceLoss, valid_mask

EPS = 2.0**-10  # exact in float32


def test_valid_range_is_open_at_zero_and_at_max_disparity():
    """Catches ``d >= 0`` and ``d <= max_disparity``."""
    gt = torch.tensor([0.0, EPS, 512.0 - 0.5, 512.0]).view(1, 1, 1, 1, 4)
    mask = valid_mask(gt, torch.ones_like(gt, dtype=torch.bool), 512.0)
    assert mask.flatten().tolist() == [False, True, True, False]


def test_logged_bad_rates_count_errors_strictly_above_the_threshold():
    """Catches ``err >= k`` and ``err >= k + 0.01`` in the training log's bad_1px / bad_3px."""
    errors = torch.tensor([1.0, 1.0 + EPS, 3.0, 3.0 + EPS])
    gt = torch.full((1, 1, 1, 1, 4), 10.0)
    _, m = SequenceLoss()([gt + errors.view(1, 1, 1, 1, 4)], [], gt, torch.ones_like(gt, dtype=torch.bool))
    assert m["bad_1px"] == pytest.approx(75.0)
    assert m["bad_3px"] == pytest.approx(25.0)
