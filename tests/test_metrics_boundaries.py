"""Metric edge cases that hand-computed integer errors cannot tell apart (docs/protocol.md).

Each test names the code change it exists to catch: bad-k rates at the threshold itself, the
TEPE pair mask on either frame of the pair, the float validity threshold, and the evaluator's
frame-count weighting across sequences.
"""

import pytest
import torch

from ppmstereo.config import load_config
from ppmstereo.evaluation.evaluator import run_evaluation
from ppmstereo.evaluation.metrics import (
    BAD_THRESHOLDS,
    EPE_PREFIX,
    TEPE_ABS_PREFIX,
    TEPE_PREFIX,
    bad_key,
    sequence_metrics,
)

# ~0.001: exact in float32 and well inside the 0.01 by which a shifted threshold would move.
EPS = 2.0**-10


@pytest.mark.parametrize("k", BAD_THRESHOLDS)
def test_bad_rates_count_errors_strictly_above_k(k):
    """Catches ``err >= k``, ``err >= k + 0.01`` and any other threshold than ``err > k``."""
    errors = torch.tensor([k - EPS, k, k + EPS, k + 0.5])  # exactly the last two are > k
    # frame 0 predicts the errors over a zero GT, frame 1 predicts 0: EPE errors are `errors`
    # (plus exact zeros, which leave the denominator), TEPE errors |p_0 - p_1| are `errors` too.
    pred = torch.stack([errors, torch.zeros(4)])[:, None]  # (T=2, H=1, W=4)
    gt = torch.zeros_like(pred)
    valid = torch.ones_like(pred, dtype=torch.bool)
    m = sequence_metrics(pred, gt, valid, tepe="both")
    for prefix in (EPE_PREFIX, TEPE_PREFIX, TEPE_ABS_PREFIX):
        assert m[bad_key(prefix, k)] == pytest.approx(50.0), prefix
    # every threshold below k counts all four, every threshold above k none of them
    for other in BAD_THRESHOLDS:
        if other < k - EPS:
            assert m[bad_key(EPE_PREFIX, other)] == pytest.approx(100.0)
        elif other > k + 0.5:
            assert m[bad_key(EPE_PREFIX, other)] == 0.0


def test_tepe_pair_needs_both_frames_valid():
    """Catches a pair mask of only ``m_t``, only ``m_{t+1}``, ``m_t | m_{t+1}``, or none."""
    pred = torch.tensor([[[1.0, 2.0, 4.0]], [[8.0, 16.0, 32.0]], [[64.0, 128.0, 256.0]]])
    gt = torch.zeros_like(pred)
    valid = torch.ones_like(pred, dtype=torch.bool)
    valid[0, 0, 0] = False  # pair (0, 1) loses pixel 0 because of its first frame
    valid[2, 0, 2] = False  # pair (1, 2) loses pixel 2 because of its second frame
    m = sequence_metrics(pred, gt, valid)
    # pair (0, 1): |2 - 16|, |4 - 32|; pair (1, 2): |8 - 64|, |16 - 128|
    assert m["disp_temp_epe_mean"] == pytest.approx((14 + 28 + 56 + 112) / 4)
    # EPE over the 7 valid pixels only (the invalid ones would add 1 and 256)
    assert m["disp_epe_mean"] == pytest.approx((2 + 4 + 8 + 16 + 32 + 64 + 128) / 7)


def test_float_valid_mask_is_thresholded_at_one_half():
    """Catches ``valid > 0`` (0.25 would count) and ``valid == 1`` (0.75 would not)."""
    pred = torch.tensor([[[1.0, 2.0, 4.0, 8.0]]])
    gt = torch.zeros_like(pred)
    valid = torch.tensor([[[0.0, 0.25, 0.75, 1.0]]])
    assert sequence_metrics(pred, gt, valid)["disp_epe_mean"] == pytest.approx((4 + 8) / 2)


def _constant_sequence(name, values):
    """A sequence whose GT is ``values[t]`` everywhere in frame t (2x32 pixels)."""
    frames = len(values)
    disparity = torch.tensor(values, dtype=torch.float32).view(frames, 1, 1, 1).expand(frames, 1, 2, 32)
    return {
        "left": torch.zeros(frames, 3, 2, 32),
        "right": torch.zeros(frames, 3, 2, 32),
        "disparity": disparity.clone(),
        "valid": torch.ones(frames, 1, 2, 32, dtype=torch.bool),
        "meta": {"dataset": "fake", "sequence": name, "frames": list(range(frames))},
    }


def test_evaluator_weights_sequences_by_frame_count(tmp_path):
    """Catches an unweighted mean over sequences, TEPE weighted by ``T - 1``, pixel pooling."""
    # zero prediction: EPE = mean GT, TEPE = mean |d_t - d_{t+1}|
    dataset = [_constant_sequence("a", [2.0, 3.0, 4.0, 5.0]), _constant_sequence("b", [10.0, 14.0])]
    cfg = load_config(None, [f"eval.output_dir={tmp_path / 'out'}", f"run.dir={tmp_path / 'runs'}",
                             "eval.method=zero"])
    res = run_evaluation(cfg, dataset=dataset)
    seq = {s["name"]: s["metrics"] for s in res["sequences"]}
    assert seq["fake/a"]["disp_epe_mean"] == pytest.approx(3.5)
    assert seq["fake/b"]["disp_epe_mean"] == pytest.approx(12.0)
    assert seq["fake/a"]["disp_temp_epe_mean"] == pytest.approx(1.0)
    assert seq["fake/b"]["disp_temp_epe_mean"] == pytest.approx(4.0)
    agg = res["aggregate"]
    assert agg["disp_epe_mean"] == pytest.approx((3.5 * 4 + 12.0 * 2) / 6)  # not 7.75
    assert agg["disp_temp_epe_mean"] == pytest.approx((1.0 * 4 + 4.0 * 2) / 6)  # not 1.75 nor 2.5
    assert agg["disp_epe_bad_3px"] == pytest.approx((50.0 * 4 + 100.0 * 2) / 6)
