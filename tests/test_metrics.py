"""Metrics against hand-computed values (DynamicStereo definitions, docs/protocol.md)."""

import math

import pytest
import torch

from ppmstereo.evaluation.metrics import aggregate, sequence_metrics, zero_prediction_metrics


def _case():
    """T=2, H=1, W=4; frame 1 pixel 3 invalid."""
    pred = torch.tensor([[[1.0, 2.0, 3.0, 4.0]], [[1.0, 2.0, 5.0, 4.0]]])  # (T, H, W)
    gt = torch.ones(2, 1, 4)
    valid = torch.ones(2, 1, 4, dtype=torch.bool)
    valid[1, 0, 3] = False
    return pred, gt, valid


def test_epe_and_bad_rates_divide_by_nonzero_errors():
    pred, gt, valid = _case()
    m = sequence_metrics(pred, gt, valid)
    # errors: frame 0 [0, 1, 2, 3], frame 1 [0, 1, 4, (invalid)]; the two exact zeros are
    # dropped from the denominator: 11 / 5, not 11 / 7.
    assert m["disp_epe_mean"] == pytest.approx(11 / 5)
    assert m["disp_epe_bad_0.5px"] == pytest.approx(100.0)
    assert m["disp_epe_bad_1px"] == pytest.approx(60.0)
    assert m["disp_epe_bad_2px"] == pytest.approx(40.0)
    assert m["disp_epe_bad_3px"] == pytest.approx(20.0)


def test_tepe_same_pixel_with_pair_mask():
    pred, gt, valid = _case()
    m = sequence_metrics(pred, gt, valid)
    # (p0 - p1) - (d0 - d1) = [0, 0, -2, masked]: one non-zero entry of 2.
    assert m["disp_temp_epe_mean"] == pytest.approx(2.0)
    assert m["disp_temp_epe_bad_0.5px"] == pytest.approx(100.0)
    assert m["disp_temp_epe_bad_1px"] == pytest.approx(100.0)
    assert m["disp_temp_epe_bad_2px"] == pytest.approx(0.0)  # strictly greater
    assert m["disp_temp_epe_bad_3px"] == pytest.approx(0.0)
    assert not any(k.startswith("disp_temp_abs") for k in m)


def test_shapes_t1hw_and_thw_agree():
    pred, gt, valid = _case()
    a = sequence_metrics(pred, gt, valid)
    b = sequence_metrics(pred[:, None], gt[:, None], valid[:, None])
    assert a == b


def test_abs_tepe_ignores_direction_of_change():
    # the prediction falls by 2 where the ground truth rises by 2 (pixel 0)
    pred = torch.tensor([[[5.0, 1.0]], [[3.0, 1.0]]])
    gt = torch.tensor([[[3.0, 1.0]], [[5.0, 1.0]]])
    valid = torch.ones_like(gt, dtype=torch.bool)
    m = sequence_metrics(pred, gt, valid, tepe="both")
    assert m["disp_temp_epe_mean"] == pytest.approx(4.0)  # |(p0 - p1) - (d0 - d1)| = |2 - (-2)|
    # magnitude-only: ||2| - |-2|| = 0 everywhere -> 0 (clamped denominator, no NaN)
    assert m["disp_temp_abs_epe_mean"] == 0.0
    assert m["disp_temp_abs_epe_bad_1px"] == 0.0
    only_abs = sequence_metrics(pred, gt, valid, tepe="abs")
    assert "disp_temp_epe_mean" not in only_abs and "disp_temp_abs_epe_mean" in only_abs
    with pytest.raises(ValueError, match="tepe"):
        sequence_metrics(pred, gt, valid, tepe="nope")


def test_exact_prediction_gives_zero_not_nan():
    gt = torch.rand(3, 1, 4, 5) * 10
    m = sequence_metrics(gt.clone(), gt, torch.ones_like(gt, dtype=torch.bool))
    assert all(v == 0.0 for v in m.values())


def test_nan_gt_is_invalid_and_single_frame_has_no_temporal_keys():
    gt = torch.tensor([[[1.0, float("nan")]]])  # (1, 1, 2)
    pred = torch.tensor([[[2.0, 100.0]]])
    m = sequence_metrics(pred, gt, torch.ones_like(gt, dtype=torch.bool))
    assert m["disp_epe_mean"] == pytest.approx(1.0)
    assert all(math.isfinite(v) for v in m.values())
    assert not any(k.startswith("disp_temp") for k in m)


def test_float_valid_mask_and_shape_errors():
    pred, gt, valid = _case()
    assert sequence_metrics(pred, gt, valid.float()) == sequence_metrics(pred, gt, valid)
    with pytest.raises(ValueError, match="shape"):
        sequence_metrics(pred, gt[:1], valid)
    with pytest.raises(ValueError, match=r"\(T, 1, H, W\)"):
        sequence_metrics(pred[None, None], gt, valid)


def test_zero_prediction_tepe_is_gt_change():
    gt = torch.tensor([[[1.0, 2.0]], [[1.0, 5.0]]])
    m = zero_prediction_metrics(gt, torch.ones_like(gt, dtype=torch.bool))
    assert m["disp_temp_epe_mean"] == pytest.approx(3.0)  # only the changing pixel counts
    assert m["disp_epe_mean"] == pytest.approx((1 + 2 + 1 + 5) / 4)


def test_aggregate_is_frame_weighted():
    out = aggregate([({"a": 1.0, "t": 2.0}, 10), ({"a": 3.0, "t": 4.0}, 30)])
    assert out["a"] == pytest.approx(2.5)
    assert out["t"] == pytest.approx(3.5)  # TEPE weighted by T, not T - 1
    # a one-frame sequence has no temporal keys: they average over the others only
    out = aggregate([({"a": 1.0}, 1), ({"a": 3.0, "t": 4.0}, 3)])
    assert out == {"a": pytest.approx(2.5), "t": pytest.approx(4.0)}
    assert aggregate([]) == {}
    with pytest.raises(ValueError):
        aggregate([({"a": 1.0}, 0)])


def test_aggregate_of_sequence_means_is_not_pixel_pooling():
    gt = torch.zeros(2, 1, 1, 2)
    valid = torch.ones_like(gt, dtype=torch.bool)
    seq_a = sequence_metrics(torch.full_like(gt, 1.0), gt, valid)  # EPE 1 over 2 frames
    seq_b = sequence_metrics(torch.full_like(gt[:1], 4.0), gt[:1], valid[:1])  # EPE 4, 1 frame
    agg = aggregate([(seq_a, 2), (seq_b, 1)])
    assert agg["disp_epe_mean"] == pytest.approx((1 * 2 + 4 * 1) / 3)
