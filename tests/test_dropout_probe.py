"""The dropout probe: frames without stereo signal, their metrics, the oracle and the blind control."""

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from ppmstereo.config import load_config
from ppmstereo.data import build_dataset, collate_stereo
from ppmstereo.data.synthetic import SyntheticStereoVideo, draw_dropout
from ppmstereo.evaluation.metrics import (
    frame_subset_metrics,
    previous_frame_oracle,
    transition_subset_metrics,
)
from ppmstereo.networks import build_model

ROOT = Path(__file__).resolve().parents[1]
PROBE = ROOT / "configs" / "data" / "synthetic_dropout.yaml"


def test_drops_never_hit_frame_zero_nor_follow_each_other():
    rng = np.random.default_rng(0)
    for prob in (0.3, 0.7, 1.0):
        for _ in range(50):
            flags = draw_dropout(rng, 12, prob)
            assert not flags[0] and not (flags[1:] & flags[:-1]).any()
    assert draw_dropout(rng, 6, 1.0).tolist() == [False, True, False, True, False, True]
    assert not draw_dropout(rng, 6, 0.0).any()


def test_dropout_keeps_the_default_clips_and_shuffles_only_dropped_right_views():
    plain = SyntheticStereoVideo("test", 2, 10, 32, 64, seed=3)
    probe = SyntheticStereoVideo("test", 2, 10, 32, 64, seed=3, dropout_prob=0.5)
    assert "dropout" not in plain[0]
    for i in range(2):
        a, b = plain[i], probe[i]
        assert torch.equal(a["left"], b["left"]) and torch.equal(a["disparity"], b["disparity"])
        assert torch.equal(a["degraded"], b["degraded"])
        flags = b["dropout"]
        assert flags.any() and not flags[0]
        for t in range(10):
            same = torch.equal(a["right"][t], b["right"][t])
            assert same != bool(flags[t])
            if flags[t]:  # a permutation of the same pixels: the colours are kept
                pa, pb = (x["right"][t].flatten(1).T.tolist() for x in (a, b))
                assert sorted(map(tuple, pa)) == sorted(map(tuple, pb))
    with pytest.raises(ValueError, match="dropout_prob"):
        SyntheticStereoVideo("test", 1, 4, 32, 64, dropout_prob=1.5)


def _match_rate(left: np.ndarray, right: np.ndarray, disp: np.ndarray, occ: np.ndarray, dmax: int = 40) -> float:
    """Fraction of visible pixels whose 7x7 SAD best match lies within 1 px of the true disparity."""
    gl, gr = left.mean(-1), right.mean(-1)
    h, w = gl.shape
    cost = np.full((dmax + 1, h, w), np.inf, np.float32)
    for d in range(dmax + 1):
        cost[d, :, d:] = cv2.boxFilter(np.abs(gl[:, d:] - gr[:, : w - d]), -1, (7, 7))
    visible = ~occ & (np.arange(w)[None] >= dmax)
    return float((np.abs(cost.argmin(0) - disp) <= 1)[visible].mean())


def test_dropout_frames_carry_no_stereo_signal():
    """The correlation of a dropped frame has no peak at the true disparity (chance is 3/41)."""
    cfg = load_config(str(PROBE), ["data.synthetic.num_test=2", "data.synthetic.eval_frames=10"])
    ds = build_dataset(cfg.data, "test")
    rates = {True: [], False: []}
    for i in range(2):
        a = ds.datasets[0].render(i) if hasattr(ds, "datasets") else ds.render(i)
        for t in range(10):
            rates[bool(a["dropout"][t])].append(_match_rate(a["left"][t], a["right"][t], a["disparity"][t],
                                                            a["occlusion"][t]))
    assert rates[True] and min(rates[False]) > 0.3 and max(rates[True]) < 0.12
    assert np.mean(rates[False]) > 0.6


def test_flags_survive_collate_and_augmentation():
    cfg = load_config("configs/train/synthetic.yaml", ["data.synthetic.num_train=2", "data.synthetic.dropout_prob=0.5",
                                                       "data.synthetic.num_frames=6"])
    ds = build_dataset(cfg.data, "train")  # with the training augmentation (crop)
    batch = collate_stereo([ds[0], ds[1]])
    assert batch.dropout.shape == (2, 6) and batch.dropout.any()
    assert batch.to("cpu").dropout is not None and not batch.dropout[:, 0].any()


def test_subset_tepe_and_the_previous_frame_oracle_by_hand():
    gt = torch.tensor([1.0, 2.0, 4.0, 5.0]).view(4, 1, 1, 1).expand(4, 1, 2, 2).clone()
    valid = torch.ones_like(gt, dtype=torch.bool)
    pred = gt.clone()
    pred[2] += 3.0  # frame 2 is off by 3
    flags = torch.tensor([False, False, True, False])
    assert frame_subset_metrics(pred, gt, valid, flags, "x")["x_mean"] == pytest.approx(3.0)
    # pairs (1, 2) and (2, 3) contain frame 2: each changes by 3 px too much
    tepe = transition_subset_metrics(pred, gt, valid, flags, "y")
    assert tepe["y_mean"] == pytest.approx(3.0) and tepe["y_bad_2px"] == pytest.approx(100.0)
    assert transition_subset_metrics(pred, gt, valid, torch.zeros(4, dtype=torch.bool), "y") == {}
    oracle, ok = previous_frame_oracle(gt, valid, flags)
    assert torch.equal(oracle[2], gt[1]) and torch.equal(oracle[3], gt[3]) and ok.all()
    assert frame_subset_metrics(oracle, gt, ok, flags, "o")["o_mean"] == pytest.approx(2.0)  # |2 - 4|
    with pytest.raises(ValueError, match="frame 0"):
        previous_frame_oracle(gt, valid, torch.tensor([True, False, False, False]))


def test_evaluator_reports_dropout_frames_and_the_oracle(tmp_path):
    from ppmstereo.evaluation.report import eval_columns, format_report, summarize
    from ppmstereo.evaluation.scoring import evaluate_predictor

    cfg = load_config(str(PROBE), [f"eval.output_dir={tmp_path}", "data.synthetic.num_test=2",
                                   "data.synthetic.eval_frames=6", "data.synthetic.height=32",
                                   "data.synthetic.width=64"])
    ds = build_dataset(cfg.data, "test")
    results = evaluate_predictor(lambda left, right: torch.full((left.shape[0], 1, *left.shape[-2:]), 5.0), ds)
    columns = eval_columns(cfg.eval.columns, dropout=True)
    summary = summarize(cfg, results, len(ds), tmp_path, None, columns)
    drops = sum(int(ds[i]["dropout"].sum()) for i in range(2))
    assert drops > 0 and summary["num_dropout_frames"] == drops
    assert "disp_epe_dropout_mean" in summary["aggregate"] and "disp_temp_epe_dropout_mean" in summary["aggregate"]
    assert summary["oracle_aggregate"]["disp_epe_dropout_mean"] < summary["aggregate"]["disp_epe_dropout_mean"]
    report = format_report(summary, results, columns)
    assert "EPE drop." in report and "oracle: previous clean frame's GT" in report
    # the clean frames (no flag) are the rest, scored alone: mean |5 - gt| over their valid pixels
    sample, first = ds[0], results[0]
    clean = ~sample["dropout"].bool()
    assert first.flag_frames["clean"] + first.flag_frames["dropout"] == first.frames
    gt, valid = sample["disparity"][clean], sample["valid"][clean].bool()
    expected = float((5.0 - gt.reshape(valid.shape))[valid].abs().mean())
    assert first.flag_metrics["clean"]["disp_epe_clean_mean"] == pytest.approx(expected, rel=1e-5)
    assert "EPE clean" in report and summary["aggregate"]["disp_epe_clean_mean"] > 0


def _tiny(control: str, tmp_path: Path):
    """The tiny preset with a control or ablation file on top."""
    combo = tmp_path / "combo.yaml"
    combo.write_text(f"base: [{ROOT / 'configs/model/ppmstereo_tiny.yaml'}, {ROOT / control}]\n")
    return load_config(str(combo))


@pytest.mark.parametrize("control, independent", [("configs/control/blind.yaml", True),
                                                  ("configs/ablation/buffer_none.yaml", False)])
def test_the_blind_control_sees_one_frame_at_a_time(control, independent, tmp_path):
    """Changing frame 2 changes no other frame's output in the blind control; `none` is not blind."""
    torch.manual_seed(0)
    model = build_model(_tiny(control, tmp_path).model).eval()
    left, right = torch.rand(1, 4, 3, 64, 96) * 255, torch.rand(1, 4, 3, 64, 96) * 255
    other = right.clone()
    other[:, 2] = torch.rand(1, 3, 64, 96) * 255
    with torch.no_grad():
        a, b = model(left, right, iters=2).disparity, model(left, other, iters=2).disparity
    changed = [float((a[:, t] - b[:, t]).abs().max()) for t in range(4)]
    assert changed[2] > 1e-4
    if independent:
        assert max(changed[:2] + changed[3:]) == 0.0
    else:
        assert max(changed[:2] + changed[3:]) > 1e-6


def test_blind_control_trains_every_parameter(tmp_path):
    torch.manual_seed(0)
    model = build_model(_tiny("configs/control/blind.yaml", tmp_path).model).train()
    left = torch.rand(1, 3, 3, 64, 96) * 255
    out = model(left, torch.roll(left, -2, dims=-1), iters=2)
    sum(p.mean() for p in [*out.predictions, *out.confidences]).backward()
    missing = [n for n, p in model.named_parameters() if p.requires_grad and (p.grad is None or not torch.isfinite(p.grad).all())]
    assert not missing
    assert not any(".time_attn." in n for n, _ in model.named_parameters())


def test_frame_subsets_clean_is_the_frames_without_any_flag():
    from ppmstereo.evaluation.scoring import frame_subsets

    both = frame_subsets({"degraded": torch.tensor([0, 1, 0, 0]), "dropout": torch.tensor([0, 0, 1, 0])})
    assert both["clean"].tolist() == [True, False, False, True] and both["dropout"].dtype == torch.bool
    assert frame_subsets({"degraded": torch.tensor([1, 0])})["clean"].tolist() == [False, True]
    assert frame_subsets({"left": torch.zeros(2)}) == {}  # real datasets carry no flags
