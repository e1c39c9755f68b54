"""Degraded frames of the synthetic data: the per-frame flag, its way through collation and
augmentation, the EPE on the flagged frames alone, and the evaluator's aggregate of it."""

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from ppmstereo.config import AugmentConfig, load_config
from ppmstereo.data import build_dataset, collate_stereo
from ppmstereo.data.augment import StereoVideoAugmentor
from ppmstereo.data.synthetic import SyntheticStereoVideo
from ppmstereo.evaluation.evaluator import run_evaluation
from ppmstereo.evaluation.metrics import frame_subset_metrics


def _ds(prob=0.2, clean=False, t=12, n=3):
    return SyntheticStereoVideo("test", n, t, 32, 64, seed=0, clean=clean, degraded_prob=prob)


def test_flags_mark_the_frames_that_were_degraded():
    noisy, clean = _ds(prob=0.4), _ds(prob=0.4, clean=True)
    found = 0
    for i in range(3):
        sample = noisy[i]
        flags = sample["degraded"]
        assert flags.dtype == torch.bool and flags.shape == (12,)
        # degraded = defocus + strong extra noise: far from the clean render of the same scene
        resid = (sample["left"] - clean[i]["left"]).flatten(1).std(dim=1)
        if flags.any() and (~flags).any():
            assert resid[flags].min() > resid[~flags].max()
            found += 1
        assert not clean[i]["degraded"].any()
    assert found >= 1


def test_default_probability_keeps_the_default_data_unchanged():
    a = SyntheticStereoVideo("val", 1, 6, 32, 64)[0]
    b = SyntheticStereoVideo("val", 1, 6, 32, 64, degraded_prob=0.2)[0]
    assert torch.equal(a["left"], b["left"]) and torch.equal(a["degraded"], b["degraded"])
    assert not _ds(prob=0.0)[0]["degraded"].any() and _ds(prob=1.0)[0]["degraded"].all()
    with pytest.raises(ValueError, match="degraded_prob"):
        _ds(prob=1.5)


def test_config_key_reaches_the_dataset():
    cfg = load_config("configs/train/synthetic.yaml", ["data.synthetic.degraded_prob=1.0", "data.synthetic.num_test=1"])
    assert build_dataset(cfg.data, "test")[0]["degraded"].all()


def test_collation_and_augmentation_keep_the_flags():
    ds = _ds(t=4)
    batch = collate_stereo([ds[0], ds[1]])
    assert batch.degraded.shape == (2, 4) and torch.equal(batch.degraded[1], ds[1]["degraded"])
    assert batch.to("cpu").degraded is not None
    without = {k: v for k, v in ds[0].items() if k != "degraded"}
    assert collate_stereo([ds[0], without]).degraded is None
    cfg = OmegaConf.structured(AugmentConfig(enabled=True, crop_size=[16, 32]))
    aug = StereoVideoAugmentor.from_config(cfg)
    arrays = ds.render(0)
    out = aug(arrays, np.random.default_rng(0))
    assert out["left"].shape[1:3] == (16, 32)
    assert np.array_equal(out["degraded"], arrays["degraded"])


def test_frame_subset_epe_by_hand():
    gt = torch.full((3, 1, 2, 2), 4.0)
    pred = gt.clone()
    pred[0] += 1.0  # frame 0: error 1 everywhere
    pred[2, 0, 0, 0] += 3.0  # frame 2: one pixel off by 3
    valid = torch.ones_like(gt, dtype=torch.bool)
    out = frame_subset_metrics(pred, gt, valid, torch.tensor([True, False, True]))
    assert out["disp_epe_degraded_mean"] == pytest.approx((4 * 1.0 + 3.0) / 5)  # non-zero entries
    assert out["disp_epe_degraded_bad_2px"] == pytest.approx(100 / 5)
    assert frame_subset_metrics(pred, gt, valid, torch.tensor([False, True, False]))["disp_epe_degraded_mean"] == 0
    assert frame_subset_metrics(pred, gt, valid, torch.zeros(3, dtype=torch.bool)) == {}
    valid[0, 0, 0, 0] = False  # an invalid pixel does not count
    out = frame_subset_metrics(pred, gt, valid, torch.tensor([True, False, False]))
    assert out["disp_epe_degraded_mean"] == pytest.approx(1.0) and out["disp_epe_degraded_bad_0.5px"] == 100
    with pytest.raises(ValueError, match="frames"):
        frame_subset_metrics(pred, gt, valid, torch.ones(2, dtype=torch.bool))


def _seq(name, flags, err):
    t = len(flags)
    gt = torch.full((t, 1, 4, 4), 5.0)
    return {
        "left": torch.full((t, 3, 4, 4), float(err)), "right": torch.zeros(t, 3, 4, 4),
        "disparity": gt, "valid": torch.ones_like(gt, dtype=torch.bool),
        "degraded": torch.tensor(flags), "meta": {"dataset": "fake", "sequence": name},
    }


def test_evaluator_weights_degraded_epe_by_degraded_frames(tmp_path):
    from ppmstereo.evaluation.report import eval_columns, summarize
    from ppmstereo.evaluation.scoring import evaluate_predictor

    # the prediction is off by the value stored in the left view: 1 px on a, 3 px on b
    data = [_seq("a", [True, False, False, False], 1), _seq("b", [True, True, True, False], 3)]
    results = evaluate_predictor(lambda left, right: 5.0 + left[:, :1], data)
    cfg = load_config(None, [f"eval.output_dir={tmp_path}"])
    res = summarize(cfg, results, 2, tmp_path, None, eval_columns(["epe", "epe_degraded"]))
    assert res["num_degraded_frames"] == 4
    # a frame mean over the 4 degraded frames (1 + 3 + 3 + 3) / 4, not the frame-weighted 2.0
    assert res["aggregate"]["disp_epe_degraded_mean"] == pytest.approx(2.5)
    assert res["aggregate"]["disp_epe_mean"] == pytest.approx(2.0)
    assert res["sequences"][1]["degraded_frames"] == 3
    assert res["sequences"][0]["metrics"]["disp_epe_degraded_mean"] == pytest.approx(1.0)
    synthetic = load_config("configs/eval/synthetic.yaml").eval
    assert ("EPE deg.", "disp_epe_degraded_mean") in eval_columns(synthetic.columns)
    sintel = load_config("configs/eval/sintel_clean.yaml").eval
    assert all(key != "disp_epe_degraded_mean" for _, key in eval_columns(sintel.columns))


def test_evaluator_scores_the_magnitude_as_the_releases_do():
    """The releases' test loops score |prediction|: a prediction of -5 px against a GT of 5 px is exact."""
    from ppmstereo.evaluation.scoring import evaluate_predictor

    data = [_seq("a", [False] * 4, 0)]
    gt = data[0]["disparity"]
    negated = lambda left, right: -gt  # noqa: E731
    assert evaluate_predictor(negated, data, abs_disparity=True)[0].metrics["disp_epe_mean"] == 0
    signed = evaluate_predictor(negated, data)[0].metrics["disp_epe_mean"]
    assert signed == pytest.approx(2 * float(gt[data[0]["valid"]].abs().mean()))
    assert load_config(None).eval.abs_disparity is True


def test_table_columns_come_from_the_eval_preset():
    from ppmstereo.evaluation.report import eval_columns

    def labels(preset, tepe="signed"):
        return [label for label, _ in eval_columns(load_config(f"configs/eval/{preset}.yaml").eval.columns, tepe)]

    assert labels("sintel_clean") == ["EPE", "δ3px", "TEPE", "δt1px", "δt3px"]
    assert labels("dynamic_replica_test") == ["EPE", "δ1px", "TEPE", "δt1px", "δt3px"]
    assert labels("synthetic")[:4] == ["EPE", "EPE deg.", "δ1px", "δ3px"]
    assert labels("sintel_final", "both")[-3:] == ["TEPE|·|", "δt1px|·|", "δt3px|·|"]
    with pytest.raises(ValueError, match="eval.columns: unknown"):
        eval_columns(["epe", "nonsense"])
