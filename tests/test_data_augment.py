"""Augmentation keeps disparity consistent with the images; deterministic per sample seed."""

import cv2
import numpy as np
import pytest
import torch

from ppmstereo.config import load_config
from ppmstereo.data import build_dataset
from ppmstereo.data.augment import StereoVideoAugmentor, masked_resize
from ppmstereo.data.synthetic import SyntheticStereoVideo


def _warp_err(a, t):
    d, occ = a["disparity"][t], a["occlusion"][t]
    h, w = d.shape
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    warped = cv2.remap(a["right"][t], xs - d, ys, cv2.INTER_LINEAR)
    ok = ~occ & a["valid"][t]
    # stay away from the resized occlusion edges (nearest-neighbour mask)
    ok &= cv2.erode(ok.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    return np.abs(warped - a["left"][t]).mean(-1)[ok]


def test_spatial_augmentation_keeps_right_to_left_warp():
    ds = SyntheticStereoVideo("train", 3, 3, 64, 128, seed=0, clean=True)
    aug = StereoVideoAugmentor(crop_size=(48, 96), min_scale=-0.2, max_scale=0.4, stretch_prob=1.0,
                               yjitter=False, photometric=False)
    errs, scaled = [], []
    for i in range(len(ds)):
        raw = ds.render(i)
        a = aug(raw, np.random.default_rng(i))
        assert a["left"].shape == (3, 48, 96, 3) and a["disparity"].shape == (3, 48, 96)
        scaled.append(a["disparity"][a["valid"]].mean() / raw["disparity"].mean())
        for t in range(3):
            errs.append(_warp_err(a, t))
    e = np.concatenate(errs)
    assert e.mean() < 2.0, e.mean()
    # the check is sensitive: the same clip with unscaled disparity does not match
    raw = ds.render(0)
    a = aug(raw, np.random.default_rng(0))
    a_bad = dict(a, disparity=a["disparity"] * 0.7)
    assert _warp_err(a_bad, 0).mean() > 2 * _warp_err(a, 0).mean()
    assert max(scaled) > 1.05  # the disparity was really rescaled


def test_photometric_is_symmetric_and_deterministic():
    ds = SyntheticStereoVideo("train", 1, 3, 64, 128, seed=0, clean=True)
    raw = ds.render(0)
    aug = StereoVideoAugmentor(crop_size=(64, 128), asymmetric_prob=0.0, eraser_prob=0.0, spatial=False)
    a = aug(raw, np.random.default_rng(5))
    b = aug(raw, np.random.default_rng(5))
    np.testing.assert_array_equal(a["left"], b["left"])
    assert not np.allclose(a["left"], raw["left"])
    # symmetric jitter is a pure per-colour mapping shared by views: identical pixels stay identical
    same = np.all(raw["left"][0] == raw["right"][0], axis=-1)
    if same.any():
        np.testing.assert_allclose(a["left"][0][same], a["right"][0][same], atol=1e-3)
    np.testing.assert_array_equal(a["disparity"], raw["disparity"])


def test_eraser_only_touches_right_view():
    ds = SyntheticStereoVideo("train", 1, 4, 64, 128, seed=0, clean=True)
    raw = ds.render(0)
    aug = StereoVideoAugmentor(crop_size=(64, 128), brightness=0, contrast=0, saturation=(1, 1), hue=0,
                               eraser_prob=1.0, spatial=False)
    a = aug(raw, np.random.default_rng(0))
    np.testing.assert_allclose(a["left"], raw["left"], atol=1e-3)
    assert not np.allclose(a["right"], raw["right"], atol=1e-3)


def test_eraser_both_views_fills_with_the_first_left_mean():
    """The releases' eraser: both views of every frame, filled with frame 0's left mean colour."""
    ds = SyntheticStereoVideo("train", 1, 3, 64, 128, seed=0, clean=True)
    raw = ds.render(0)
    aug = StereoVideoAugmentor(crop_size=(64, 128), brightness=0, contrast=0, saturation=(1, 1), hue=0,
                               eraser_prob=1.0, eraser_views="both", eraser_fill="first_left_mean",
                               spatial=False)
    a = aug(raw, np.random.default_rng(0))
    first_mean = np.asarray(raw["left"][0], np.float32).reshape(-1, 3).mean(axis=0)
    for view in ("left", "right"):
        for t in range(3):
            changed = np.abs(a[view][t] - raw[view][t]).max(-1) > 1e-3
            assert changed.any(), (view, t)
            fills = np.unique(a[view][t][changed].round(2), axis=0)
            # frame 0's left is erased first with its own mean; later fills see its rectangles
            assert len(fills) <= 4
    left0 = np.abs(a["left"][0] - raw["left"][0]).max(-1) > 1e-3
    np.testing.assert_allclose(a["left"][0][left0][0], first_mean, atol=1e-3)


@pytest.mark.parametrize("crop, size, sides", [((384, 512), None, (60, 120)), ((384, 512), [50, 100], (50, 100)),
                                              ((320, 512), None, (50, 100))])
def test_eraser_rectangle_sides(crop, size, sides):
    """Scaled with the crop by default; DynamicStereo's fixed 50-99 px with eraser_size."""

    class Recording:  # the generator, recording the ranges drawn from
        def __init__(self):
            self.rng, self.ranges = np.random.default_rng(0), set()

        def random(self):
            return self.rng.random()

        def integers(self, lo, hi):
            self.ranges.add((lo, hi))
            return self.rng.integers(lo, hi)

    rng = Recording()
    aug = StereoVideoAugmentor(crop_size=crop, eraser_prob=1.0, eraser_size=size, spatial=False)
    aug._erase({"left": np.zeros((2, 40, 60, 3), np.float32), "right": np.zeros((2, 40, 60, 3), np.float32)}, rng)
    assert rng.ranges == {(1, 3), (0, 60), (0, 40), sides}


def test_eraser_rejects_unknown_choices():
    with pytest.raises(ValueError, match="eraser_views"):
        StereoVideoAugmentor(eraser_views="left")
    with pytest.raises(ValueError, match="eraser_fill"):
        StereoVideoAugmentor(eraser_fill="zero")
    with pytest.raises(ValueError, match="eraser_size"):
        StereoVideoAugmentor(eraser_size=[100, 50])


def test_masked_resize_does_not_bleed_invalid():
    d = np.full((1, 8, 8), 10.0, np.float32)
    v = np.ones((1, 8, 8), bool)
    v[0, :, :4] = False
    d[0, :, :4] = 0.0
    out, ok = masked_resize(d, v, (16, 16))
    assert np.all(out[ok] == 10.0) and ok.sum() > 0 and not ok[:, :, :7].any()


def test_train_only_and_epoch_seeded_augmentation(tmp_path):
    (tmp_path / "a.yaml").write_text(
        "data:\n  augment: {enabled: true, crop_size: [32, 64]}\n"
        "  synthetic: {num_train: 2, num_val: 1, num_frames: 2, eval_frames: 2}\n"
    )
    cfg = load_config(str(tmp_path / "a.yaml"))
    train, val = build_dataset(cfg.data, "train"), build_dataset(cfg.data, "val")
    assert train[0]["left"].shape == (2, 3, 32, 64) and val[0]["left"].shape == (2, 3, 64, 128)
    first = train[0]["left"]
    assert torch.equal(first, train[0]["left"])
    train.set_epoch(1)
    assert not torch.equal(first, train[0]["left"])
